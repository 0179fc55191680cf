"""Bayesian hyper-parameter search of the sideslip networks (paper section 3: "the training
procedures' user-defined parameters are optimised through a Bayesian optimisation").

Optuna TPE (or GP) over architecture (depth, widths, dropout, LSTM window) and training
(learning rate, batch size). The paper's configuration is the first trial, so the search can
only improve on it. Every epoch reports the validation loss and a median pruner stops trials
that fall behind. The study lives in a persistent storage (a journal file by default, any RDB
URL such as PostgreSQL for many workers); a killed search resumes where it stopped: finished
trials are kept, the one that was running is failed and queued again with the same
parameters. Every finished trial's network is saved next to the study, so the best one can be
taken without retraining.

`search_network` is the search stage's whole recipe (the study, then the best network's
validation KPIs and its MC-dropout calibration on the validation set); `SearchSettings` is
params.yaml's `search:` section, whose `budgets` hold every budget and `budget` names the one
in use. Library code: no params.yaml, no MLflow. A stage passes a TrialTracker to log trials.

The modules, each importing only those above it:
    settings   SearchSettings, SearchBudget, KindBudgets, UncertaintySettings
    space      the search space; a trial's parameters as a NetworkSpec and TrainConfig
    samples    the search's tensors (Samples), shared by the trials and the champion
    study      Optuna's sampler, pruner, stale-trial recovery; SearchResult
    artifacts  the trials' artifact store (file system or S3) and their networks in it
    run        run_search: the study's trials and their objective
    champion   the champion's seeds (train_champion, SeedRun), validation KPIs, caps
    recipe     search_network and NetworkSearch: the stage's recipe and what it ships
This package exposes their public names.
"""

from pipeline.tuning.search.artifacts import (
    PrefixedArtifactStore,
    download_network,
    make_artifact_store,
    upload_network,
)
from pipeline.tuning.search.champion import (
    SEED_THREADS,
    VALIDATION_KPIS,
    WALL_CLOCK_CAPPED,
    SeedRun,
    network_kpis,
    train_champion,
    validation_kpis,
    wall_clock_caps,
)
from pipeline.tuning.search.recipe import (
    SEEDS_DIR,
    NetworkSearch,
    model_example,
    search_network,
)
from pipeline.tuning.search.run import run_search
from pipeline.tuning.search.samples import VAL_BURN_IN, VAL_PIECE, Samples, prepare_samples
from pipeline.tuning.search.settings import (
    PRUNERS,
    SAMPLERS,
    KindBudgets,
    KindSpaces,
    SearchBudget,
    SearchSettings,
    SearchSpace,
    UncertaintySettings,
    budget_space,
)
from pipeline.tuning.search.space import (
    PAPER_SEQUENCE,
    check_space,
    paper_params,
    suggest,
    trial_config,
)
from pipeline.tuning.search.study import (
    SearchResult,
    make_pruner,
    make_sampler,
    recover_interrupted,
    sampled_rank,
)

__all__ = [
    "PAPER_SEQUENCE",
    "PRUNERS",
    "SAMPLERS",
    "SEEDS_DIR",
    "SEED_THREADS",
    "VALIDATION_KPIS",
    "VAL_BURN_IN",
    "VAL_PIECE",
    "WALL_CLOCK_CAPPED",
    "KindBudgets",
    "KindSpaces",
    "NetworkSearch",
    "PrefixedArtifactStore",
    "Samples",
    "SearchBudget",
    "SearchResult",
    "SearchSettings",
    "SearchSpace",
    "SeedRun",
    "UncertaintySettings",
    "check_space",
    "budget_space",
    "download_network",
    "make_artifact_store",
    "make_pruner",
    "make_sampler",
    "model_example",
    "network_kpis",
    "paper_params",
    "prepare_samples",
    "recover_interrupted",
    "run_search",
    "sampled_rank",
    "search_network",
    "suggest",
    "train_champion",
    "trial_config",
    "upload_network",
    "validation_kpis",
    "wall_clock_caps",
]

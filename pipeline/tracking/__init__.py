"""MLflow conventions shared by every stage.

One experiment for the pipeline; one run per stage execution, tagged so that a run in the UI
can be traced back to the exact pipeline state: stage, estimator, git commit, and digests of the
stage's params and of its input data.

The modules, each importing only those above it:
    provenance   digests of params and files, the git commit, params as flat keys
    store        the tracking URI, mlflow imported lazily, the probe, the experiment
    runs         stage_run and what a stage logs on it; off while the server is down
    trials       TrialRuns: one nested run per tuning or search trial
    registry     an estimator as a registered model version; its aliases; promote
    evaluations  an evaluation as a parent run with a child per estimator and protocol
This package exposes their public names.
"""

from pipeline.tracking.evaluations import (
    CAUSAL_STAGE,
    EVALUATION_STAGE,
    RESULTS_STAGE,
    evaluation_children,
    find_evaluation,
    log_evaluation,
    run_tags,
)
from pipeline.tracking.provenance import (
    files_digest,
    flatten,
    git_commit,
    params_digest,
    settings_params,
    short_commit,
)
from pipeline.tracking.registry import (
    CHALLENGER,
    CHAMPION,
    log_estimator_model,
    promote,
    set_alias,
)
from pipeline.tracking.runs import (
    LONG_STAGES,
    OFFLINE_RUN,
    child_run,
    log_artifact,
    log_artifacts,
    log_dataset,
    log_metrics,
    log_params,
    log_split,
    log_torch_model,
    offline,
    set_tag,
    stage_run,
)
from pipeline.tracking.store import (
    DEFAULT_TRACKING_URI,
    EXPERIMENT,
    experiment_id,
    probe,
    tracking_uri,
)
from pipeline.tracking.trials import TrialRuns, log_tuning, trial_run_name

__all__ = [
    "CAUSAL_STAGE",
    "CHALLENGER",
    "CHAMPION",
    "DEFAULT_TRACKING_URI",
    "EVALUATION_STAGE",
    "EXPERIMENT",
    "LONG_STAGES",
    "OFFLINE_RUN",
    "RESULTS_STAGE",
    "TrialRuns",
    "child_run",
    "evaluation_children",
    "experiment_id",
    "files_digest",
    "find_evaluation",
    "flatten",
    "git_commit",
    "log_artifact",
    "log_artifacts",
    "log_dataset",
    "log_estimator_model",
    "log_evaluation",
    "log_metrics",
    "log_params",
    "log_split",
    "log_torch_model",
    "offline",
    "params_digest",
    "probe",
    "promote",
    "run_tags",
    "set_alias",
    "set_tag",
    "settings_params",
    "short_commit",
    "stage_run",
    "tracking_uri",
    "log_tuning",
    "trial_run_name",
]

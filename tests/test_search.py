"""The networks' hyper-parameter search: paper trial first, pruning, persistence and resume
after kill -9, determinism, and the search stage with its MLflow runs and outputs."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
import torch
import yaml

from pipeline.estimators import networks as nets
from pipeline.estimators import sample_sets, toy_data, training
from pipeline.estimators.registry import NOT_APPLICABLE_FILE, NotApplicableError
from pipeline.io.canonical import content_hash, write_dataset
from pipeline.schema import NO_TYRE_FORCES, WHEEL_FORCES
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning import search
from pipeline.tuning.storage import make_storage
from pipeline.tuning.trials import NullTracker
from stages.common import read_timings
from tests.repo_params import repo_section

REPO = Path(__file__).resolve().parents[1]
AY_NL = 4.0  # m/s^2, the paper's non-linear range (params.yaml evaluate.ay_nl)
SPACES = from_params(search.KindSpaces, repo_section("search")["space"], "search.space")


def space_of(name: str, b: search.SearchBudget | None = None) -> search.SearchSpace:
    """Network `name`'s search space of params.yaml, narrowed by budget `b` if given."""
    space = getattr(SPACES, nets.variant(name).kind)
    return space if b is None else search.budget_space(space, b)


def budget(**kw) -> search.SearchBudget:
    fields = {"val_stride": 1, "patience": None, "n_startup_trials": 10, "timeout_s": None}
    fields |= {"min_epochs": 1, "reduction_factor": 3, "final_max_epochs": 2, "seeds": 1}
    fields |= {"final_max_s": None}
    fields |= {"lstm_modes": None, "antisymmetric": None, "paper_lstm_mode": None}
    fields |= {"pruner": "hyperband", "final_epoch_samples": None, "final_lr_patience": None}
    fields |= {"bootstrap_count": 0, "seed_workers": 1}
    return search.SearchBudget(**{**fields, **kw})


TINY = budget(
    n_trials=3,
    max_epochs=3,
    epoch_samples=800,
    val_stride=2,
    n_startup_trials=2,
)


@pytest.fixture(scope="module", autouse=True)
def _torch() -> None:
    # one thread: on a shared 2-core machine two threads contend and run many times slower
    nets.configure_torch(1)


@pytest.fixture(scope="module")
def frames() -> list[pd.DataFrame]:
    return toy_data.toy_manoeuvres(8, 300, seed=11)


def _run(frames, tmp_path: Path, name: str = "ffnn", budget=TINY, seed: int = 0, **kw):
    journal = tmp_path / "studies" / f"{name}.journal"
    return search.run_search(
        name,
        frames[:6],
        frames[6:],
        LowPass(),
        budget,
        make_storage(None, journal),
        f"{name}-fp0123456789",
        search.make_artifact_store(None, tmp_path / "studies" / "artifacts"),
        seed=seed,
        sampler="tpe",
        space=kw.pop("space", None) or space_of(name, budget),
        progress=False,
        **kw,
    )


def test_the_paper_configuration_is_the_first_trial(frames, tmp_path: Path) -> None:
    for name in ("ffnn_tyre", "rnn"):
        result = _run(
            frames,
            tmp_path,
            name,
            budget(n_trials=1, max_epochs=1, epoch_samples=300, val_stride=3),
        )
        first = result.trials[0]
        assert first["paper"] and first["state"] == "COMPLETE"
        assert first["params"] == search.paper_params(name)
        folder = search.download_network(
            search.make_artifact_store(None, tmp_path / "studies" / "artifacts"),
            result.best_artifacts,
            tmp_path / f"best-{name}",
        )
        spec = nets.load_network(folder).spec
        assert spec.hidden == list(nets.PAPER_HIDDEN[name])
        assert spec.training["lr"] == (8e-4 if name.startswith("ffnn") else 5e-4)
        assert spec.training["optimiser"] == ("adam" if name.startswith("ffnn") else "nadam")
    assert search.paper_params("rnn")["window"] == 20


def test_the_paper_lstm_trial_trains_in_the_budgets_mode(frames, tmp_path: Path) -> None:
    """The default budget enqueues the paper's LSTM in sequence mode (its window mode costs
    ~16x per target and alone ate the 45-s budget, issue 14); the paper's keeps window."""
    seq = budget(n_trials=1, max_epochs=1, epoch_samples=300, val_stride=3)
    seq = search.SearchBudget(**{**vars(seq), "paper_lstm_mode": "sequence"})
    result = _run(frames, tmp_path, "rnn", seq)
    first = result.trials[0]
    assert first["paper"] and first["params"] == search.paper_params("rnn", "sequence")
    assert first["params"]["lstm_mode"] == "sequence" and "window" not in first["params"]
    folder = search.download_network(
        search.make_artifact_store(None, tmp_path / "studies" / "artifacts"),
        result.best_artifacts,
        tmp_path / "best",
    )
    spec = nets.load_network(folder).spec
    assert spec.is_sequence and spec.hidden == list(nets.PAPER_HIDDEN["rnn"])
    assert spec.training["lr"] == 5e-4 and spec.training["batch_size"] == 1024
    repo = yaml.safe_load((REPO / "params.yaml").read_text())["search"]["budgets"]
    assert repo["default"]["lstm"]["paper_lstm_mode"] == "sequence"
    assert repo["paper"]["lstm"]["paper_lstm_mode"] == "window"
    with pytest.raises(ValueError, match="paper_lstm_mode"):
        search.SearchBudget(**{**vars(seq), "paper_lstm_mode": "chunks"})


def test_the_lstm_space_holds_both_modes_and_the_mirror_prior(frames) -> None:
    space = space_of("rnn")
    assert space.lstm_modes == ("sequence", "window") and space.antisymmetric == (False, True)
    fixed = {"n_layers": 1, "units_l0": 16, "dropout": 0.1, "lr": 1e-3, "antisymmetric": True}
    seq = search.suggest(
        optuna.trial.FixedTrial(
            {**fixed, "lstm_mode": "sequence", "chunk_len": 50, "seq_batch_size": 1024}
        ),
        "rnn",
        space,
    )
    assert "window" not in seq and "batch_size" not in seq  # conditional on the mode
    win = search.suggest(
        optuna.trial.FixedTrial({**fixed, "lstm_mode": "window", "window": 10, "batch_size": 128}),
        "rnn",
        space,
    )
    assert "chunk_len" not in win and win["window"] == 10
    b = budget(n_trials=1, max_epochs=1, epoch_samples=400, final_max_epochs=2, seeds=1)
    samples = search.prepare_samples("rnn", frames[:6], frames[6:], LowPass(), b, space, "cpu")
    (run,) = search.train_champion(seq, samples, frames[6:], b, 0, AY_NL, progress=False)
    spec = run.network.spec
    assert spec.lstm_mode == "sequence" and spec.antisymmetric and spec.chunk_len == 50
    assert spec.training["batch_size"] == 1024 and np.isfinite(run.val_kpis["rmse"])
    # the antisymmetric network got the mirror-consistent normalisation, the plain one not
    assert samples.get(True)[0].antisymmetric and not samples.get(False)[0].antisymmetric
    # a budget narrows the space; one without the paper's window mode is refused
    narrow = space_of("rnn", replace(b, lstm_modes=["window"], antisymmetric=[False]))
    assert narrow.lstm_modes == ("window",) and narrow.antisymmetric == (False,)
    with pytest.raises(ValueError, match="excludes the paper"):
        search.check_space("rnn", space_of("rnn", replace(b, lstm_modes=["sequence"])))
    # a sequence-mode paper trial needs the sequence mode, not the window one
    sequence_only = space_of("rnn", replace(b, lstm_modes=["sequence"]))
    search.check_space("rnn", sequence_only, "sequence")
    with pytest.raises(ValueError, match="excludes the paper"):
        search.check_space("rnn", narrow, "sequence")


def test_a_space_without_the_paper_configuration_is_refused() -> None:
    with pytest.raises(ValueError, match="excludes the paper"):
        search.check_space("ffnn", replace(space_of("ffnn"), units=(16, 200)))
    with pytest.raises(ValueError, match="LSTM modes"):
        replace(space_of("rnn"), lstm_modes=("window", "stateful"))


def test_more_trials_resume_the_study_without_redoing_finished_ones(frames, tmp_path) -> None:
    first = _run(frames, tmp_path, budget=TINY)
    again = _run(frames, tmp_path, budget=TINY)  # nothing left to do
    assert [t["value"] for t in again.trials] == [t["value"] for t in first.trials]
    more = _run(frames, tmp_path, budget=budget(**{**vars(TINY), "n_trials": 4}))
    assert len(more.trials) == 4
    assert [t["value"] for t in more.trials[:3]] == [t["value"] for t in first.trials]
    # a different fingerprint (other data or settings) is a different study
    other = search.run_search(
        "ffnn",
        frames[:6],
        frames[6:],
        LowPass(),
        TINY,
        make_storage(None, tmp_path / "studies" / "ffnn.journal"),
        "ffnn-another",
        search.make_artifact_store(None, tmp_path / "studies" / "artifacts"),
        seed=0,
        sampler="tpe",
        space=space_of("ffnn", TINY),
        progress=False,
    )
    assert other.study_name != first.study_name and len(other.trials) == 3


def test_a_killed_search_resumes_and_retries_the_interrupted_trial(frames, tmp_path) -> None:
    data = tmp_path / "frames.pkl"
    pd.to_pickle(frames, data)
    script = textwrap.dedent(
        f"""
        import os, signal, contextlib
        import pandas as pd
        import torch
        from pipeline.signal import LowPass
        from pipeline.tuning import search
        from pipeline.tuning.storage import make_storage
        from pipeline.tuning.trials import NullTracker
        from tests.test_search import TINY, space_of

        class Killer(NullTracker):
            number = None
            @contextlib.contextmanager
            def trial(self, number, params, study=""):
                self.number = number
                yield
            def epoch(self, epoch, train_loss, val_loss):
                if self.number == 1 and epoch == 0:
                    os.kill(os.getpid(), signal.SIGKILL)

        torch.set_num_threads(1)
        frames = pd.read_pickle({str(data)!r})
        search.run_search("ffnn", frames[:6], frames[6:], LowPass(), TINY,
            make_storage(None, {str(tmp_path / "studies" / "ffnn.journal")!r}),
            "ffnn-fp0123456789",
            search.make_artifact_store(None, {str(tmp_path / "studies" / "artifacts")!r}),
            seed=0, sampler="tpe", space=space_of("ffnn", TINY), progress=False,
            tracker=Killer())
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, timeout=120)
    assert proc.returncode == -9
    storage = make_storage(None, tmp_path / "studies" / "ffnn.journal")
    before = optuna.load_study(study_name="ffnn-fp0123456789", storage=storage).get_trials()
    assert [t.state.name for t in before] == ["COMPLETE", "RUNNING"]

    result = _run(frames, tmp_path)
    assert result.resumed_trials == 1
    states = [t["state"] for t in result.trials]
    assert states[0] == "COMPLETE" and states[1] == "FAIL"
    assert result.trials[0]["value"] == before[0].value  # the finished trial was not redone
    retry = result.trials[2]
    assert retry["params"] == before[1].params and retry["state"] in ("COMPLETE", "PRUNED")
    assert sum(s in ("COMPLETE", "PRUNED") for s in states) == TINY.n_trials


# rungs at 1, 2 and 4 epochs, every trial drawn at random (no sampler model yet)
RUNGS = budget(
    n_trials=10,
    max_epochs=4,
    min_epochs=1,
    reduction_factor=2,
    epoch_samples=300,
    val_stride=2,
    n_startup_trials=10,
)


@pytest.mark.parametrize("pruner", search.PRUNERS)
def test_hyperband_stops_trials_at_its_rungs(frames, tmp_path, pruner: str) -> None:
    pruning = replace(RUNGS, pruner=pruner)
    expected = {"hyperband": "HyperbandPruner", "asha": "SuccessiveHalvingPruner"}[pruner]
    assert type(search.make_pruner(pruning)).__name__ == expected
    result = _run(frames, tmp_path, budget=pruning, seed=3)
    pruned = [t for t in result.trials if t["state"] == "PRUNED"]
    assert pruned, [t["state"] for t in result.trials]
    # Hyperband's rungs with min 1 and factor 2 up to 4 epochs: a trial stops after 1 or 2
    assert {t["epochs"] for t in pruned} <= {1, 2}
    complete = [t for t in result.trials if t["state"] == "COMPLETE"]
    assert all(t["epochs"] == pruning.max_epochs for t in complete)
    assert result.best_value == min(t["value"] for t in complete)
    assert result.counts() == {
        "n_trials": 10,
        "n_complete": len(complete),
        "n_pruned": len(pruned),
        "n_failed": 0,
    }
    # every finished trial's network is in the artifact store, none of the pruned ones
    assert all(t["model_artifacts"] for t in complete)
    assert not any("model_artifacts" in t for t in pruned)


def test_bootstrap_trials_stop_at_the_first_rung_but_the_paper_trial_runs_in_full(
    frames, tmp_path
) -> None:
    """bootstrap_count: the first k trials to reach a rung stop there (nothing to compare
    them with yet), except the enqueued paper trial, the reference, which runs max_epochs."""
    bootstrapped = replace(RUNGS, n_trials=4, pruner="asha", bootstrap_count=3)
    assert search.make_pruner(bootstrapped)._bootstrap_count == 3
    result = _run(frames, tmp_path, budget=bootstrapped, seed=3)
    states = [(t["paper"], t["state"], t["epochs"]) for t in result.trials]
    # the paper's trial and two more fill the first rung's bootstrap; the fourth competes
    assert states[:3] == [(True, "COMPLETE", 4), (False, "PRUNED", 1), (False, "PRUNED", 1)]
    assert result.best_number in (0, 3)


def test_the_timeout_ends_the_trials_before_n_trials(frames, tmp_path) -> None:
    timed = budget(n_trials=50, max_epochs=5, epoch_samples=300, timeout_s=1e-3)
    result = _run(frames, tmp_path, budget=timed)
    # the deadline stops the first trial after its first epoch (of one step), not at
    # max_epochs; with no finished trial in the study it finishes with that network, so
    # that there is a best trial
    assert result.timed_out and len(result.trials) == 1
    (first,) = result.trials
    assert first["state"] == "COMPLETE" and first["stopped_at_deadline"]
    assert first["model_artifacts"] and first["epochs"] == 1


class SlowSecondTrial(NullTracker):
    """Makes trial 1's first epoch last `seconds` longer (a slow configuration)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.number: int | None = None

    @contextlib.contextmanager
    def trial(self, number, params, study=""):
        self.number = number
        yield

    def epoch(self, epoch, train_loss, val_loss):
        if self.number == 1 and epoch == 0:
            time.sleep(self.seconds)


def test_a_trial_running_at_the_deadline_is_stopped_and_pruned(frames, tmp_path) -> None:
    """optimize(timeout=) only stops new trials; the deadline also stops the running one, at
    its next step, so the trials' wall-clock is timeout_s plus one step and one validation."""
    # one rung at the last epoch: Hyperband prunes nothing, only the deadline stops a trial
    timed = budget(n_trials=50, max_epochs=3, min_epochs=3, epoch_samples=300, timeout_s=3.0)
    # trial 1 starts after the deadline was set, so its epoch 0 ends past it
    result = _run(frames, tmp_path, budget=timed, tracker=SlowSecondTrial(3.2))
    assert result.timed_out and result.seconds < 3.2 + 3.0
    states = [t["state"] for t in result.trials]
    assert states[0] == "COMPLETE" and states[1] == "PRUNED" and len(states) == 2
    slow = result.trials[1]
    # pruned with the epoch it reported, no network kept (a finished trial exists)
    assert slow["stopped_at_deadline"] and slow["epochs"] == 1
    assert "model_artifacts" not in slow and result.best_number == 0


def test_a_deadline_cuts_an_epoch_short_and_still_validates_it(frames) -> None:
    spec = sample_sets.fit_spec(nets.paper_spec("ffnn"), frames[:6])
    train = sample_sets.build_samples(frames[:6], spec)
    val = sample_sets.build_samples(frames[6:], spec)
    config = training.TrainConfig(batch_size=8, max_epochs=50, patience=50)
    start = time.perf_counter()
    result = training.train_network(spec, train, val, config, progress=False, deadline=start)
    # one step of 8 samples, then the validation: a network whose loss is known
    assert result.timed_out and result.epochs == 1 and result.samples_seen == 8
    assert np.isfinite(result.best_val_loss) and result.best_epoch == 0
    # max_seconds is the same limit, mid-epoch too
    capped = training.train_network(
        spec, train, val, replace(config, max_seconds=1e-9), progress=False
    )
    assert capped.timed_out and capped.samples_seen == 8


def test_the_search_is_deterministic(frames, tmp_path) -> None:
    a = _run(frames, tmp_path / "a", seed=4)
    b = _run(frames, tmp_path / "b", seed=4)
    assert [(t["params"], t["value"]) for t in a.trials] == [
        (t["params"], t["value"]) for t in b.trials
    ]


def test_a_search_stopped_and_resumed_draws_what_an_uninterrupted_one_draws(
    frames, tmp_path
) -> None:
    """The sampler is re-seeded from the study's history before every trial: a process that
    resumes a study (after a kill, or with a larger n_trials) does not restart its random
    stream, so trials past the start-up ones are the same as in one uninterrupted run."""
    six = budget(**{**vars(TINY), "n_trials": 6})
    whole = _run(frames, tmp_path / "whole", budget=six, seed=4)
    _run(frames, tmp_path / "parts", budget=TINY, seed=4)  # 3 trials, then the process ends
    resumed = _run(frames, tmp_path / "parts", budget=six, seed=4)
    # more than the start-up trials, so the sampler's model (and its random stream) chose some
    assert TINY.n_startup_trials < 3 < six.n_trials
    assert [(t["params"], t["value"]) for t in resumed.trials] == [
        (t["params"], t["value"]) for t in whole.trials
    ]


def test_the_champions_seeds_are_the_same_in_one_process_or_two(frames, tmp_path) -> None:
    """Each seed trains on one torch thread wherever it runs, so seed_workers changes the
    time only, not the networks (and a busy or smaller machine changes neither)."""
    name = "ffnn"
    base = budget(n_trials=1, max_epochs=2, epoch_samples=500, val_stride=2, seeds=3)
    samples = search.prepare_samples(
        name, frames[:6], frames[6:], LowPass(), base, space_of(name, base), "cpu"
    )
    params = search.paper_params(name)
    one = search.train_champion(params, samples, frames[6:], base, 7, AY_NL, progress=False)
    two = search.train_champion(
        params, samples, frames[6:], replace(base, seed_workers=2), 7, AY_NL, progress=False
    )
    assert [r.seed for r in one] == [r.seed for r in two] == [7, 8, 9]
    for a, b in zip(one, two, strict=True):
        assert a.val_loss == b.val_loss and a.epochs == b.epochs
        for (key, wa), wb in zip(
            a.network.module.state_dict().items(),
            b.network.module.state_dict().values(),
            strict=True,
        ):
            assert torch.equal(wa, wb), key
    # the seeds differ from each other: the comparison above could have failed
    assert len({r.val_loss for r in one}) == 3


# --- the stage ------------------------------------------------------------------------------


def small_search(**overrides) -> dict:
    """params.yaml's search section with a small `default` budget (the rest as given)."""
    section = repo_section("search", **overrides)
    default = section["budgets"]["default"]
    small = {"timeout_s": None, "min_epochs": 1, "final_max_epochs": 2, "seeds": 2}
    default["ffnn"].update(n_trials=2, max_epochs=2, epoch_samples=500, **small)
    default["lstm"].update(n_trials=1, max_epochs=1, epoch_samples=200, **small)
    return section


def _dataset(root: Path, tyre_forces: bool) -> None:
    frames = toy_data.toy_manoeuvres(8, 300, seed=5, tyre_forces=True)
    if not tyre_forces:
        frames = [f.drop(columns=list(WHEEL_FORCES)) for f in frames]
    ids = [f"m{i:02d}" for i in range(len(frames))]
    manifest = pd.DataFrame(
        {
            "manoeuvre_id": ids,
            "type": "slalom",
            "esc": True,
            "source_file": ids,
            "n_samples": [len(f) for f in frames],
            "duration_s": [len(f) / 100 for f in frames],
            "content_hash": [content_hash(f) for f in frames],
        }
    )
    write_dataset(root / "data" / "filtered", manifest, dict(zip(ids, frames, strict=True)))
    split = {"train": ids[:5], "val": ids[5:7], "test": ids[7:]}
    (root / "data" / "split.json").write_text(json.dumps(split))
    params = {
        "seed": 1,
        "threads": {"torch": 1, "numba": 1},
        "filter": {"mode": "zero_phase", "cutoff_hz": 5.0, "numtaps": 51, "window": "hamming"},
        "search": small_search(),
        "evaluate": {"ay_nl": AY_NL},
        "causal": repo_section("causal"),
    }
    (root / "params.yaml").write_text(yaml.safe_dump(params))


def test_the_search_stage_writes_the_model_report_and_mlflow_runs(tmp_path, monkeypatch):
    import mlflow

    from stages import search as stage

    _dataset(tmp_path, tyre_forces=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert stage.main(["ffnn_tyre"]) == 0

    report = json.loads((tmp_path / "reports" / "search" / "ffnn_tyre.json").read_text())
    assert report["trials"][0]["paper"] and len(report["trials"]) == 2
    assert report["n_trials"] == 2 and report["timed_out"] is False
    # the trials' networks are in the artifact store, not in a folder of trial networks
    artifacts = tmp_path / "studies" / "search" / "ffnn_tyre" / "artifacts"
    # the artifact ids are drawn anew by every run: beside the report, with its timings
    assert "model_artifacts" not in report["best"]
    ids = read_timings(tmp_path / "reports" / "search" / "ffnn_tyre.json")["best"][
        "model_artifacts"
    ]
    assert {p.name for p in artifacts.iterdir()} >= set(ids.values())
    seeds = tmp_path / "models" / "networks" / "ffnn_tyre" / "seeds"
    assert sorted(p.name for p in seeds.iterdir()) == ["0", "1"]
    assert set(report["val_kpis_deg"]) == {"rmse", "rmse_nl", "me", "me_nl"}
    network = nets.load_network(tmp_path / "models" / "networks" / "ffnn_tyre")
    assert network.needs_tyre_forces
    assert report["best"]["params"] == report["trials"][report["best"]["trial"]]["params"]
    # the KPIs in the report are the saved model's on the validation manoeuvres
    val = [pd.read_parquet(tmp_path / "data" / "filtered" / f"m0{i}.parquet") for i in (5, 6)]
    kpis = search.network_kpis(network, val, AY_NL)
    assert kpis == pytest.approx(report["val_kpis_deg"])

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["sideslip-pipeline"])
    parent = runs[runs["tags.mlflow.parentRunId"].isna()]
    children = runs[runs["tags.mlflow.parentRunId"].notna()]
    assert len(parent) == 1 and len(children) == 2
    assert set(children["tags.study"]) == {report["study"]} and set(children["tags.trial"]) == {
        "0",
        "1",
    }
    assert parent.iloc[0]["tags.estimator"] == "ffnn_tyre"
    assert parent.iloc[0]["metrics.val_rmse"] == pytest.approx(kpis["rmse"])
    for run in report["champion"]["seeds"]:
        assert parent.iloc[0][f"metrics.seed{run['index']}_val_rmse"] == pytest.approx(
            run["val_kpis_deg"]["rmse"]
        )
    # the paper's trial, never pruned, logs each of its epochs
    paper = children[children["tags.trial"] == "0"].iloc[0]
    history = mlflow.MlflowClient().get_metric_history(paper["run_id"], "val_loss")
    assert [m.step for m in history] == [0, 1]
    models = mlflow.search_logged_models(experiment_ids=[parent.iloc[0]["experiment_id"]])
    assert list(models["name"]) == ["ffnn_tyre"]
    assert models.iloc[0]["source_run_id"] == parent.iloc[0]["run_id"]
    logged = mlflow.pytorch.load_model(f"models:/{models.iloc[0]['model_id']}")
    x = np.random.default_rng(0).random((4, 17), dtype=np.float32)
    import torch

    with torch.no_grad():
        np.testing.assert_allclose(logged(torch.from_numpy(x)), network.module(torch.from_numpy(x)))


def test_the_stage_skips_tyre_variants_without_forces(tmp_path, monkeypatch) -> None:
    from stages import search as stage

    _dataset(tmp_path, tyre_forces=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert stage.main(["rnn_tyre"]) == 0
    report = json.loads((tmp_path / "reports" / "search" / "rnn_tyre.json").read_text())
    assert report == {"estimator": "rnn_tyre", "not_applicable": NO_TYRE_FORCES}
    with pytest.raises(NotApplicableError, match="not trained"):
        nets.load_network(tmp_path / "models" / "networks" / "rnn_tyre")
    # every output dvc.yaml declares exists and says why
    study = tmp_path / "studies" / "search" / "rnn_tyre" / NOT_APPLICABLE_FILE
    assert json.loads(study.read_text()) == report
    import mlflow

    runs = mlflow.search_runs(experiment_names=["sideslip-pipeline"])
    assert list(runs["tags.not_applicable"]) == [NO_TYRE_FORCES]
    assert list(runs["tags.stage"]) == ["search"]


# --- the library entry point -----------------------------------------------------------------


def _settings(**overrides):
    from pipeline.settings import from_params

    return from_params(search.SearchSettings, small_search(**overrides), "search")


def test_search_network_records_the_validation_kpis_in_the_spec(frames, tmp_path) -> None:
    lowpass = LowPass()
    settings = _settings()

    def search_ffnn() -> search.NetworkSearch:
        study = tmp_path / "study"
        return search.search_network(
            "ffnn", frames[:6], frames[6:], lowpass, settings, 2, study, AY_NL, progress=False
        )

    found = search_ffnn()
    assert len(found.study.trials) == 2 and found.study.trials[0]["paper"]
    assert found.val_kpis == search.network_kpis(found.network, frames[6:], AY_NL)
    assert search.validation_kpis(found.network) == found.val_kpis
    assert found.network.spec.uncertainty["passes"] == settings.uncertainty.passes_ffnn
    # the champion trained with two seeds; the shipped one has the lower validation loss
    assert [run.seed for run in found.seeds] == [2, 3]
    assert found.seeds[found.shipped].val_loss == min(run.val_loss for run in found.seeds)
    assert found.val_kpis == found.seeds[found.shipped].val_kpis
    assert found.seeds[0].val_loss != found.seeds[1].val_loss  # the seed changes the network
    folder = found.save(tmp_path / "model")
    saved = nets.load_network(folder)
    assert search.validation_kpis(saved) == pytest.approx(found.val_kpis)
    assert saved.spec.uncertainty == found.network.spec.uncertainty
    for run in found.seeds:
        seed_net = nets.load_network(folder / search.SEEDS_DIR / str(run.index))
        assert search.network_kpis(seed_net, frames[6:], AY_NL) == pytest.approx(run.val_kpis)
        assert seed_net.spec.training["seed"] == run.seed
    report = found.report()
    champion = report["champion"]
    assert champion["shipped"] == found.shipped and len(champion["seeds"]) == 2
    rmse = [run.val_kpis["rmse"] for run in found.seeds]
    assert champion["val_kpis_deg"]["rmse"]["median"] == pytest.approx(np.median(rmse))
    assert champion["val_kpis_deg"]["rmse"]["spread"] == pytest.approx(max(rmse) - min(rmse))
    assert report["n_trials"] == 2 and report["n_complete"] + report["n_pruned"] == 2
    metrics = found.metrics()
    assert metrics["seed1_val_rmse"] == found.seeds[1].val_kpis["rmse"]
    assert metrics["seeds_val_rmse_median"] == pytest.approx(np.median(rmse))
    assert report["budget_name"] == "default" and report["storage"] == "journal"
    assert report["budget"]["n_trials"] == 2 and report["val_kpis_deg"] == found.val_kpis
    assert found.metrics()["val_rmse"] == found.val_kpis["rmse"]

    # the same inputs resume the study; other data is another study
    again = search_ffnn()
    assert again.study.study_name == found.study.study_name
    assert again.study.trials == found.study.trials
    other = search.search_network(
        "ffnn",
        frames[1:7],
        frames[7:],
        lowpass,
        settings,
        2,
        tmp_path / "study",
        AY_NL,
        worker=True,
    )
    assert other is None  # a worker trains and writes nothing else
    names = {
        s.study_name
        for s in optuna.get_all_study_summaries(
            make_storage(None, tmp_path / "study/study.journal")
        )
    }
    assert len(names) == 2 and found.study.study_name in names


def test_the_seed_spread_is_median_and_range_without_nans() -> None:
    from pipeline.metrics import seed_spread

    runs = [
        {"rmse": 0.3, "rmse_nl": 0.5, "me": 1.0, "me_nl": float("nan")},
        {"rmse": 0.1, "rmse_nl": 0.7, "me": 2.0, "me_nl": float("nan")},
        {"rmse": 0.2, "rmse_nl": 0.6, "me": 4.0, "me_nl": float("nan")},
    ]
    spread = seed_spread(runs)
    assert spread["rmse"] == pytest.approx({"median": 0.2, "min": 0.1, "max": 0.3, "spread": 0.2})
    assert spread["me"]["median"] == 2.0 and spread["me"]["spread"] == 3.0
    assert all(np.isnan(v) for v in spread["me_nl"].values())


def test_search_settings_are_read_strictly() -> None:
    from pipeline.settings import SettingsError

    with pytest.raises(SettingsError, match="search.budget 'huge' is not one of"):
        _settings(budget="huge")
    with pytest.raises(SettingsError, match=r"unknown key 'search\.profile'"):
        _settings(profile="tiny")
    section = small_search()
    section["budgets"]["tiny"]["ffnn"]["n_trails"] = 3
    from pipeline.settings import from_params

    with pytest.raises(SettingsError, match=r"unknown key 'search\.budgets\.tiny\.ffnn\.n_trails'"):
        from_params(search.SearchSettings, section, "search")
    assert _settings(budget="paper").budget_for("rnn_tyre").n_trials == 40


def test_network_kpis_count_the_non_linear_range_they_are_given(frames) -> None:
    """The search's validation KPIs use the caller's |ay| threshold (params.yaml
    evaluate.ay_nl), not a constant of their own."""

    class Offset:
        def predict_filtered(self, frame: pd.DataFrame) -> pd.DataFrame:
            ramp = np.linspace(0.0, 0.02, len(frame))  # an error that differs sample by sample
            return pd.DataFrame({"beta_hat": frame["beta"].to_numpy() + ramp})

    val = frames[6:]
    everywhere = search.network_kpis(Offset(), val, 0.0)
    paper = search.network_kpis(Offset(), val, AY_NL)
    assert everywhere["rmse_nl"] == pytest.approx(everywhere["rmse"])
    assert paper["rmse"] == everywhere["rmse"]
    assert paper["rmse_nl"] != pytest.approx(everywhere["rmse_nl"])

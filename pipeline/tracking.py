"""MLflow conventions shared by every stage.

One experiment for the pipeline; one run per stage execution, tagged so that a run in the UI
can be traced back to the exact pipeline state: stage, estimator, git commit, and digests of the
stage's params and of its input data.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import subprocess
import time
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

EXPERIMENT = "sideslip-pipeline"
DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"


def tracking_uri() -> str:
    """MLFLOW_TRACKING_URI when set (a team server), else the SQLite file in the repository."""
    return os.environ.get("MLFLOW_TRACKING_URI", DEFAULT_TRACKING_URI)


def params_digest(params: Mapping[str, Any]) -> str:
    """A stable digest of a params mapping (key order does not matter)."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.md5(blob).hexdigest()


def files_digest(paths: Iterable[str | Path]) -> str:
    """A digest of the content of files and folders (recursively, in sorted order)."""
    digest = hashlib.md5()
    for root in sorted(Path(p) for p in paths):
        files = sorted(root.rglob("*")) if root.is_dir() else [root]
        for path in files:
            if path.is_file():
                digest.update(str(path.relative_to(root.parent)).encode())
                with path.open("rb") as handle:
                    for chunk in iter(lambda: handle.read(1 << 20), b""):
                        digest.update(chunk)
    return digest.hexdigest()


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested params as dotted keys, the form MLflow's params view shows well."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def _mlflow():
    # imported lazily: mlflow takes seconds to import and pure library users never need it
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    return mlflow


# Why MLflow tracking is off in this process, or None. stage_run sets it when the tracking
# server does not answer: an outage then costs the stage's MLflow records (its run, params,
# trials), never its DVC outputs, and every logging call below does nothing. The evaluation
# itself is replayed from the files by `python -m stages.log_results` once the server is back.
_offline: str | None = None
OFFLINE_RUN = SimpleNamespace(
    info=SimpleNamespace(run_id="offline (tracking server down)", experiment_id=None)
)


def offline() -> str | None:
    return _offline


def probe(timeout_s: float = 5.0) -> str | None:
    """None when the tracking store can be reached (a local one always; a server that answers
    at all, whatever the status: a login page is not an outage), else why not."""
    uri = tracking_uri()
    if not uri.startswith(("http://", "https://")):
        return None
    import urllib.error
    import urllib.request

    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout_s).close()
    except urllib.error.HTTPError:
        return None
    except (OSError, ValueError) as err:
        return f"the tracking server {uri} does not answer ({err})"
    return None


@contextlib.contextmanager
def _sqlite_init_lock() -> Iterator[None]:
    """Held while a process first opens a SQLite tracking store: MLflow creates its schema on
    first use, and tuning workers that start together on a new mlflow.db would otherwise run
    the same migrations at once ("table ... already exists")."""
    uri = tracking_uri()
    if not uri.startswith("sqlite:///"):
        yield
        return
    import fcntl

    db = Path(uri.removeprefix("sqlite:///"))
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".init-lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def experiment_id() -> str:
    """The pipeline's experiment, created on first use. Workers that start together against a
    new server race to create it; the loser reads the winner's, rather than falling back to
    the Default experiment."""
    mlflow = _mlflow()
    with _sqlite_init_lock():
        mlflow.get_experiment_by_name(EXPERIMENT)  # creates a new store's schema, one at a time
    for _ in range(5):
        experiment = mlflow.get_experiment_by_name(EXPERIMENT)
        if experiment is not None:
            return experiment.experiment_id
        try:
            return mlflow.create_experiment(EXPERIMENT)
        except Exception:  # RESOURCE_ALREADY_EXISTS from the race, or a transient error
            time.sleep(0.2)
    raise RuntimeError(
        f"cannot create or find the MLflow experiment '{EXPERIMENT}' at {tracking_uri()}"
    )


LONG_STAGES = ("tune", "search", "hybrid", "causal")


@contextlib.contextmanager
def stage_run(
    stage: str,
    params: Mapping[str, Any],
    inputs: Iterable[str | Path] = (),
    estimator: str | None = None,
    run_name: str | None = None,
) -> Iterator[Any]:
    """An MLflow run for one stage execution, with the pipeline's tags and params logged; with
    the tracking server down, a warning and no run (`offline`): the stage runs all the same."""
    global _offline
    _offline = probe()
    if _offline is not None:
        logging.getLogger(__name__).warning(
            "MLflow tracking is off for %s: %s. Its outputs are written as usual; its run, "
            "params and trials are not logged (the evaluation is: run `python -m "
            "stages.log_results` once the server is back)",
            stage,
            _offline,
        )
        yield OFFLINE_RUN
        return
    mlflow = _mlflow()
    inputs = [p for p in inputs if Path(p).exists()]
    tags = {
        "stage": stage,
        "git_commit": git_commit(),
        "params_digest": params_digest(params),
        "inputs_digest": files_digest(inputs) if inputs else "none",
        "inputs": ",".join(str(p) for p in inputs),
    }
    if estimator:
        tags["estimator"] = estimator
    name = run_name or (f"{stage}@{estimator}" if estimator else stage)
    with mlflow.start_run(
        run_name=name,
        tags=tags,
        experiment_id=experiment_id(),
        # CPU, memory (and GPU where there is one) every 10 s of the stages that take minutes
        log_system_metrics=stage in LONG_STAGES,
    ) as run:
        log_params(params)
        yield run


@contextlib.contextmanager
def child_run(
    name: str, params: Mapping[str, Any] | None = None, tags: Mapping[str, str] | None = None
) -> Iterator[Any]:
    """A nested run under the active one (one per tuning trial or search trial), with the
    parent's `stage` and `estimator` tags, so the README's tag filters find the trials too."""
    if _offline is not None:
        yield OFFLINE_RUN
        return
    mlflow = _mlflow()
    parent = mlflow.active_run()
    experiment = parent.info.experiment_id if parent else experiment_id()
    run_tags = {}
    if parent is not None:
        parent_tags = mlflow.get_run(parent.info.run_id).data.tags
        run_tags = {k: parent_tags[k] for k in ("stage", "estimator") if k in parent_tags}
    run_tags |= dict(tags or {})
    with mlflow.start_run(
        run_name=name, nested=True, experiment_id=experiment, tags=run_tags
    ) as run:
        if params:
            mlflow.log_params({k: str(v)[:500] for k, v in flatten(params).items()})
        yield run


def log_dataset(manifest: Any, name: str, source: str, context: str) -> None:
    """Record a dataset (its manifest) as a run input, so MLflow shows its digest."""
    if _offline is not None:
        return
    mlflow = _mlflow()
    with warnings.catch_warnings():
        # a local path 'can be interpreted in multiple ways', and the manifest's integer
        # columns draw a schema hint: both are about model serving, not a dataset record
        warnings.simplefilter("ignore", UserWarning)
        dataset = mlflow.data.from_pandas(manifest, source=source, name=name)
        mlflow.log_input(dataset, context=context)


def log_split(
    manifest: Any, split: Mapping[str, Any], source: str, subsets=("train", "val")
) -> None:
    """The manoeuvres a stage fits and selects on as the run's inputs, one dataset per subset
    (the manifest's rows of its ids; context = the subset), so that a run says what it saw."""
    for subset in subsets:
        ids = set(split.get(subset, ()))
        if ids:
            rows = manifest[manifest["manoeuvre_id"].isin(ids)].reset_index(drop=True)
            log_dataset(rows, subset, source, subset)


def set_tag(key: str, value: str) -> None:
    if _offline is not None:
        return
    _mlflow().set_tag(key, value[:5000])


def log_metrics(metrics: Mapping[str, float], step: int | None = None) -> None:
    if _offline is not None:
        return
    mlflow = _mlflow()
    mlflow.log_metrics({k: float(v) for k, v in metrics.items()}, step=step)


def log_artifact(path: str | Path, artifact_path: str | None = None) -> None:
    """A file on the active run, under `artifact_path` (a model and a report of the same name
    must not share one: the second would replace the first)."""
    if _offline is not None:
        return
    _mlflow().log_artifact(str(path), artifact_path=artifact_path)


def settings_params(settings: Any, drop: Iterable[str] = ()) -> dict[str, Any]:
    """A settings dataclass as run params, without its `storage` (workers reach one database
    by different URLs, and a URL may hold a password, which has no place here) and `drop`."""
    from pipeline.settings import to_params

    skip = {"storage", *drop}
    return {k: v for k, v in to_params(settings).items() if k not in skip}


def log_params(params: Mapping[str, Any]) -> None:
    """Params of the active run (values as text, MLflow's 500-character cap)."""
    if _offline is not None:
        return
    flat = {k: str(v)[:500] for k, v in flatten(params).items()}
    items = list(flat.items())
    for start in range(0, len(items), 100):  # MLflow caps a batch at 100 params
        _mlflow().log_params(dict(items[start : start + 100]))


def log_artifacts(folder: str | Path, artifact_path: str | None = None) -> None:
    if _offline is not None:
        return
    _mlflow().log_artifacts(str(folder), artifact_path=artifact_path)


def trial_run_name(estimator: str, number: int, study: str = "") -> str:
    """`ekf-s2-007` for evaluation 7 of a tuning study's stage 2, `rnn-trial-012` otherwise."""
    stage = study.rsplit("-stage", 1)[1] if "-stage" in study else ""
    return (
        f"{estimator}-s{stage}-{number:03d}"
        if stage.isdigit()
        else (f"{estimator}-trial-{number:03d}")
    )


class TrialRuns:
    """One nested run per trial (pipeline.tuning.trials.TrialTracker), opened when the trial
    starts and closed when it ends, so MLflow shows its real start and end times; tagged with
    the stage, estimator, study and trial number. Network trials log their losses per epoch;
    a tuning evaluation logs its cost at step = its rank in the study. Each worker process
    nests its trials under its own stage run; the `study` tag groups the trials of all
    workers on one study. Written with the client in three batched calls per trial (the
    fluent API takes about twice as many transactions), so a tuning evaluation waits on the
    tracking store as little as it can."""

    def __init__(self, estimator: str) -> None:
        self.estimator = estimator
        self.run_ids: dict[str, str] = {}  # trial run name -> run id, for results known later
        self._run_id: str | None = None  # the trial open now

    @contextlib.contextmanager
    def trial(self, number: int, params: dict[str, Any], study: str = "") -> Iterator[str]:
        from mlflow.entities import Param

        if _offline is not None:
            yield OFFLINE_RUN.info.run_id
            return
        mlflow = _mlflow()
        parent = mlflow.active_run()
        client = mlflow.MlflowClient()
        tags = {"trial": str(number), "estimator": self.estimator}
        if study:
            tags["study"] = study
        if parent is not None:
            parent_tags = parent.data.tags
            tags |= {k: parent_tags[k] for k in ("stage", "estimator") if k in parent_tags}
            tags["mlflow.parentRunId"] = parent.info.run_id
        experiment = parent.info.experiment_id if parent else experiment_id()
        name = trial_run_name(self.estimator, number, study)
        run = client.create_run(experiment, tags=tags, run_name=name)
        run_id = run.info.run_id
        self.run_ids[name] = run_id
        flat = [Param(k, str(v)[:500]) for k, v in flatten(params).items()]
        if flat:
            client.log_batch(run_id, params=flat)
        self._run_id = run_id
        status = "FAILED"
        try:
            yield run_id
            status = "FINISHED"
        finally:
            self._run_id = None
            client.set_terminated(run_id, status=status)

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None:
        self._log({"train_loss": train_loss, "val_loss": val_loss}, step=epoch)

    def end(
        self, state: str, value: float | None, attrs: dict[str, Any], step: int | None = None
    ) -> None:
        import math

        metrics = {k: float(v) for k, v in attrs.items() if isinstance(v, int | float)}
        if value is not None and math.isfinite(value):
            metrics["best_val_loss"] = float(value)
        self._log(metrics, step=step or 0, tags={"trial_state": state})

    def _log(
        self, metrics: Mapping[str, float], step: int, tags: Mapping[str, str] | None = None
    ) -> None:
        from mlflow.entities import Metric, RunTag

        if _offline is not None:
            return
        if self._run_id is None:
            raise RuntimeError("a trial's results are logged inside its trial() context")
        now = int(time.time() * 1000)
        client = _mlflow().MlflowClient()
        client.log_batch(
            self._run_id,
            metrics=[Metric(k, float(v), now, step) for k, v in metrics.items()],
            tags=[RunTag(k, v) for k, v in (tags or {}).items()],
        )

    def log_after(self, name: str, metrics: Mapping[str, float | None], step: int = 0) -> None:
        """Results known only after the study (a tuning evaluation's validation cost) on the
        finished run of trial `name`; a trial this process did not run is left alone."""
        import math

        from mlflow.entities import Metric

        run_id = self.run_ids.get(name)
        values = {k: float(v) for k, v in metrics.items() if v is not None and math.isfinite(v)}
        if run_id is None or not values or _offline is not None:
            return
        now = int(time.time() * 1000)
        _mlflow().MlflowClient().log_batch(
            run_id, metrics=[Metric(k, v, now, step) for k, v in values.items()]
        )


def log_torch_model(name: str, module: Any, example: Any, output: Any, folder: str | Path) -> None:
    """A trained network on the active run: as an MLflow PyTorch model (`example` in, `output`
    out, for its signature) and as the pipeline's own folder `folder` (which applies the
    low-pass and normalisation itself), under `<name>_network`."""
    if _offline is not None:
        return
    import torch
    from mlflow.models import infer_signature

    mlflow = _mlflow()
    with warnings.catch_warnings():
        # torch.export's notice about nn.LSTM's flat weights; the pickled model is unaffected
        warnings.simplefilter("ignore", UserWarning)
        mlflow.pytorch.log_model(
            module,
            name=name,
            input_example=example,
            signature=infer_signature(example, output),
            # pinned rather than inferred: inference re-imports the model in a subprocess
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "numpy"],
        )
    mlflow.log_artifacts(str(folder), artifact_path=f"{name}_network")


# ------------------------------------------------------------------ evaluations and models

EVALUATION_STAGE = "evaluation"  # the parent run of one evaluation
RESULTS_STAGE = "evaluate"  # its children, one per estimator (the README's filter)
CAUSAL_STAGE = "evaluate_causal"  # its children of the deployable protocol
CHAMPION, CHALLENGER = "champion", "challenger"


def short_commit() -> str:
    return git_commit()[:7]


def find_evaluation(digest: str) -> Any | None:
    """The finished parent run logged for this results digest, or None."""
    mlflow = _mlflow()
    runs = mlflow.search_runs(
        experiment_ids=[experiment_id()],
        filter_string=(
            f"tags.stage = '{EVALUATION_STAGE}' and tags.results_digest = '{digest}' "
            "and attributes.status = 'FINISHED'"
        ),
        output_format="list",
        max_results=1,
    )
    return runs[0] if runs else None


def run_tags(run_id: str) -> dict[str, str]:
    return dict(_mlflow().get_run(run_id).data.tags)


def evaluation_children(parent_run_id: str) -> list[Any]:
    """The per-estimator runs of an evaluation, in the order they were logged."""
    mlflow = _mlflow()
    runs = mlflow.search_runs(
        experiment_ids=[experiment_id()],
        filter_string=f"tags.mlflow.parentRunId = '{parent_run_id}'",
        output_format="list",
        order_by=["attributes.start_time ASC"],
    )
    return runs


def log_evaluation(
    evaluation: Any,
    models: Mapping[tuple[str, str], Any],
    entries: Sequence[Any],
    challengers: Mapping[str, Any],
    test_set: Any | None = None,
    reports_digest: str = "",
    cards: Mapping[tuple[str, str], str] | None = None,
) -> tuple[str, bool]:
    """One evaluation (pipeline.results.Evaluation) as a parent run with its report files as
    artifacts and one child per estimator (params, KPIs, tags); each of `entries`
    (pipeline.results.ModelEntry: an estimator under a protocol) with its packaged model in
    `models` ((estimator, protocol) -> pipeline.mlflow_model.PackagedModel) also as a pyfunc
    model, registered as a version of its signature's and protocol's registered model, its
    KPIs linked to the model and to `test_set` (a DataFrame of the test manoeuvres, logged as
    a dataset), its model card (`cards`, pipeline.results.model_card) as the version's
    description. `challenger` moves, per
    registered model, to the version of `challengers` (chosen on validation); `champion` is
    left alone (stages/promote.py moves it). Nothing is logged when a finished parent with the
    same digest exists. Returns (parent run id, whether it was logged now)."""
    found = find_evaluation(evaluation.digest)
    if found is not None:
        return found.info.run_id, False
    mlflow = _mlflow()
    common = {
        "results_digest": evaluation.digest,
        "reports_digest": reports_digest,
        "evaluation": evaluation.run_name,
        "git_commit": evaluation.commit,
        "data_source": evaluation.source,
    }
    dataset = None
    if test_set is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # see log_dataset
            dataset = mlflow.data.from_pandas(
                test_set, source=evaluation.source, name=f"test set ({evaluation.source})"
            )
    by_estimator: dict[str, list[Any]] = {}
    for entry in entries:
        by_estimator.setdefault(entry.estimator, []).append(entry)
    versions: dict[tuple[str, str], str] = {}
    with mlflow.start_run(
        run_name=evaluation.run_name,
        experiment_id=experiment_id(),
        tags={"stage": EVALUATION_STAGE, **common},
    ) as parent:
        log_params(evaluation.params)
        log_metrics(evaluation.metrics)
        if dataset is not None:
            mlflow.log_input(dataset, context="test")
        for path in evaluation.artifacts:
            if Path(path).is_dir():
                mlflow.log_artifacts(str(path), artifact_path=f"reports/{Path(path).name}")
            else:
                mlflow.log_artifact(str(path), artifact_path="reports")
        for result in evaluation.estimators:
            own = {e.protocol: e for e in by_estimator.get(result.name, [])}
            for protocol, stage in (("zero_phase", RESULTS_STAGE), ("causal", CAUSAL_STAGE)):
                entry = own.get(protocol)
                if protocol == "causal" and entry is None:
                    continue  # no causal model of this estimator: no second run
                with mlflow.start_run(
                    run_name=f"{stage}@{result.name}",
                    nested=True,
                    experiment_id=parent.info.experiment_id,
                    tags={"stage": stage, "protocol": protocol, **common, **result.tags},
                ):
                    log_params(result.params)
                    metrics = result.metrics if protocol == "zero_phase" else {}
                    if entry is None:
                        log_metrics(metrics)
                        continue
                    metrics = metrics or {f"kpi/{k}": v for k, v in entry.test_kpis.items()}
                    challenger = challengers.get(entry.registered_model) is entry
                    tags = {
                        **common,
                        "protocol": protocol,
                        "measurements": entry.measurements,
                        "challenger": str(challenger).lower(),
                        "validation_rmse": str(entry.validation_rmse),
                    }
                    versions[(result.name, protocol)] = log_estimator_model(
                        entry,
                        models[(result.name, protocol)],
                        result.params,
                        tags,
                        metrics,
                        dataset,
                        (cards or {}).get((result.name, protocol), ""),
                    )
    for model_name, entry in challengers.items():
        version = versions.get((entry.estimator, entry.protocol))
        if version is not None:
            set_alias(model_name, CHALLENGER, version)
    return parent.info.run_id, True


def log_estimator_model(
    entry: Any,
    model: Any,
    params: Mapping[str, Any],
    tags: Mapping[str, str],
    metrics: Mapping[str, float],
    dataset: Any | None = None,
    description: str = "",
) -> str:
    """A trained estimator packaged as a pyfunc model (pipeline.mlflow_model.PackagedModel) on
    the active run, named `<estimator>-<protocol>`, registered as a new version of
    `entry.registered_model` with `tags`; its tuned parameters are the model's params, its KPIs
    `metrics` are logged to the run after the model so that they belong to it (and to
    `dataset`), `description` (its model card) the version's. The signature names the
    canonical input channels (SI units, also in the model's metadata) and the outputs (rad).
    Returns the version."""
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    from pipeline.schema import UNITS

    mlflow = _mlflow()
    # MLflow draws a progress bar per artifact copied, cursor codes in a `dvc repro` log
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    signature = ModelSignature(
        inputs=Schema([ColSpec("double", c) for c in model.inputs]),
        outputs=Schema([ColSpec("double", c) for c in model.outputs]),
    )
    units = {c: UNITS.get(c, "rad") for c in (*model.inputs, *model.outputs)}
    pyfunc_log = logging.getLogger("mlflow.pyfunc")
    level = pyfunc_log.level
    # its warning about pickling the python model, once per model: the pickle holds only the
    # estimator's name, its files travel as the model's artifacts
    pyfunc_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pip-requirements hints about the local project
            info = mlflow.pyfunc.log_model(
                name=f"{entry.estimator}-{entry.protocol}",
                python_model=model.python_model,
                artifacts=dict(model.artifacts),
                signature=signature,
                # pinned rather than inferred (inference imports the model in a subprocess,
                # seconds per model); the project itself must be installed where it loads
                pip_requirements=_requirements(),
                metadata={"units": units, "protocol": entry.protocol},
                params={k: str(v)[:500] for k, v in params.items()},
                tags={"estimator": entry.estimator, "protocol": entry.protocol},
                registered_model_name=entry.registered_model,
            )
    finally:
        pyfunc_log.setLevel(level)
    if metrics:
        mlflow.log_metrics(dict(metrics), model_id=info.model_id, dataset=dataset)
    version = str(info.registered_model_version)
    client = mlflow.MlflowClient()
    # the LoggedModel that holds the KPIs; this store leaves the version's model_id unset
    own = {"estimator": entry.estimator, "model_id": info.model_id}
    for key, value in {**own, **tags}.items():
        client.set_model_version_tag(entry.registered_model, version, key, str(value))
    if description:
        client.update_model_version(entry.registered_model, version, description=description)
    return version


def _requirements() -> list[str]:
    from importlib.metadata import PackageNotFoundError, version

    out = []
    for package in ("numpy", "pandas", "scipy", "numba", "torch"):
        try:
            out.append(f"{package}=={version(package).split('+')[0]}")
        except PackageNotFoundError:
            out.append(package)
    return out


def set_alias(model_name: str, alias: str, version: str) -> None:
    _mlflow().MlflowClient().set_registered_model_alias(model_name, alias, version)


def promote(reports_digest: str, model_names: Sequence[str]) -> dict[str, str]:
    """After the pull request of an evaluation is merged: `champion` of each registered model
    to the version that evaluation logged as its challenger (the one chosen on validation),
    found by the digest of its git-tracked reports. Returns {model: version} of the moves;
    a model without such a version keeps its champion."""
    client = _mlflow().MlflowClient()
    moved = {}
    for name in model_names:
        try:
            found = client.search_model_versions(
                f"name = '{name}' and tags.reports_digest = '{reports_digest}'"
            )
        except Exception as err:  # a model never registered on this server
            if "RESOURCE_DOES_NOT_EXIST" in str(err):
                continue
            raise
        chosen = [v.version for v in found if v.tags.get("challenger") == "true"]
        if chosen:
            moved[name] = str(max(int(v) for v in chosen))
            set_alias(name, CHAMPION, moved[name])
    return moved

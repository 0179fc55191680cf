"""Links into the MLflow UI for one logged evaluation: its estimators' KPIs side by side in
Chart view, the compare page of their runs, and the filter that finds them by hand (printed by
the log_results stage; `make ui` serves them)."""

from __future__ import annotations

import json
import os
from urllib.parse import quote, urlencode

from pipeline import tracking
from pipeline.results import KPI


def ui_base() -> str:
    uri = tracking.tracking_uri()
    if uri.startswith(("http://", "https://")):
        return uri.rstrip("/")
    host = os.environ.get("MLFLOW_HOST", "127.0.0.1")
    return f"http://{host}:{os.environ.get('MLFLOW_PORT', '5000')}"


def results_filter(digest: str) -> str:
    """The runs filter of one evaluation's estimator runs."""
    return f"tags.stage = '{tracking.RESULTS_STAGE}' and tags.results_digest = '{digest}'"


def chart_url(base: str, experiment: str, digest: str) -> str:
    """The experiment page in Chart view showing one evaluation's estimator runs: one bar chart
    per KPI, the estimators side by side, best rmse first. Sorted by a metric rather than by time: the UI then lists
    the runs flat instead of folding them under their parent run."""
    query = urlencode(
        {
            "searchFilter": results_filter(digest),
            "orderByKey": f"metrics.`{KPI}rmse`",
            "orderByAsc": "true",
            "compareRunsMode": "CHART",
        },
        quote_via=quote,
    )
    return f"{base}/#/experiments/{experiment}/runs?{query}"


def compare_url(base: str, experiment: str, run_ids: list[str]) -> str:
    """The MLflow UI's compare page of these runs (its route: runs and experiments as JSON
    lists in the query)."""
    runs = quote(json.dumps(run_ids, separators=(",", ":")))
    experiments = quote(json.dumps([experiment]))
    return f"{base}/#/compare-runs?runs={runs}&experiments={experiments}"


def instructions(parent_run_id: str) -> str:
    """How to see the estimators side by side in the MLflow UI (`make ui` first)."""
    experiment = tracking.experiment_id()
    tags = tracking.run_tags(parent_run_id)
    children = tracking.evaluation_children(parent_run_id)
    base = ui_base()
    return "\n".join(
        [
            f"MLflow: '{tags['evaluation']}' (run {parent_run_id}), {len(children)} estimator "
            "runs. With `make ui` running, open",
            f"  the KPIs of every estimator side by side: "
            f"{chart_url(base, experiment, tags['results_digest'])}",
            f"  params and metrics in one table: "
            f"{compare_url(base, experiment, [r.info.run_id for r in children])}",
            f"  by hand: experiment '{tracking.EXPERIMENT}', search "
            f"{results_filter(tags['results_digest'])},",
            "  Sort by rmse, Chart view (the first section holds the four KPIs).",
        ]
    )

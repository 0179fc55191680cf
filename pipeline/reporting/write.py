"""The one place the evaluation's reports are written to disk.

Everything else in pipeline.reporting builds strings, DataFrames and matplotlib Figures; the
evaluate stage hands them here (Kedro's split of reporting nodes from the datasets that save
them). Same inputs, same bytes: JSON with NaN as null (DVC reads null as missing), PNGs without
the Software metadata, so that DVC sees no change where the numbers did not change.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from matplotlib.figure import Figure

from pipeline.reproducibility import json_default

if TYPE_CHECKING:
    from pipeline.evaluate.result import EvaluationResult

PNG_DPI = 110
PLOTS_SUBDIR = Path("plots") / "evaluate"  # one DVC out; reports/plots/ holds other stages' too


def json_safe(value: Any) -> Any:
    """NaN and infinities as None (JSON has no NaN), through dicts, lists and tuples."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def _json_text(payload: Any) -> str:
    return json.dumps(json_safe(payload), indent=2, sort_keys=False, default=json_default)


def write_json(path: str | Path, payload: Any) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(_json_text(payload) + "\n")
    return path


def as_written(payload: Any) -> Any:
    """`payload` as write_json writes it and json.load reads it back (NaN as None, tuples as
    lists): what a reader of the file sees, for a consumer in the same process."""
    return json.loads(_json_text(payload))


def write_text(path: str | Path, text: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def write_figures(outputs: Mapping[str, pd.DataFrame | Figure], out_dir: str | Path) -> list[Path]:
    """Each output under out_dir by its file name, in order: a DataFrame as CSV, a Figure as
    PNG. Returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, output in outputs.items():
        path = out_dir / name
        if isinstance(output, Figure):
            output.savefig(path, dpi=PNG_DPI, metadata={"Software": None})
        elif isinstance(output, pd.DataFrame):
            output.to_csv(path, index=False)
        else:
            raise TypeError(f"{name}: cannot write a {type(output).__name__}")
        written.append(path)
    return written


def write_reports(result: EvaluationResult, reports_dir: str | Path) -> list[Path]:
    """reports/: metrics.json, metrics_powered.json and uncertainty.json (the DVC metrics),
    power.json, seeds.json, kpi_details.json,
    kpi_tables.md, findings.md, per_manoeuvre.csv and plots/evaluate/ (emptied first: a figure
    this run cannot draw must not survive from the last one). Returns the report files (the
    figures not included)."""
    reports_dir = Path(reports_dir)
    plots_dir = reports_dir / PLOTS_SUBDIR
    reports_dir.mkdir(parents=True, exist_ok=True)
    if plots_dir.exists():
        shutil.rmtree(plots_dir)
    figures = write_figures(result.plots.outputs, plots_dir)
    per_manoeuvre = reports_dir / "per_manoeuvre.csv"
    result.per_manoeuvre.to_csv(per_manoeuvre, index=False, float_format="%.6g")
    return [
        write_json(reports_dir / "metrics.json", result.metrics()),
        # its own metrics file: the regression gate reads metrics.json as lower-is-better KPIs
        write_json(reports_dir / "uncertainty.json", result.uncertainty_metrics()),
        write_json(reports_dir / "power.json", result.power()),
        write_json(reports_dir / "metrics_powered.json", result.metrics_powered()),
        # every seed of the searched networks on the test set (metrics.json keeps the shipped)
        write_json(reports_dir / "seeds.json", result.seeds),
        write_json(reports_dir / "kpi_details.json", result.details([str(p) for p in figures])),
        write_text(reports_dir / "kpi_tables.md", result.kpi_tables_markdown()),
        write_text(reports_dir / "findings.md", result.findings_markdown()),
        per_manoeuvre,
    ]

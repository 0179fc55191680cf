"""The regression gate command (not a DVC stage: it judges a finished `dvc repro`).

    python -m stages.gate --baseline main --baseline-models .retrain/champion_models   # paired
    python -m stages.gate --baseline old/metrics.json                                # unpaired

With --baseline-models (the champion's models/, as the retrain pulled them before its repro):
the champion is scored on this run's test manoeuvres and each KPI's paired bootstrap interval
against this run's reports/per_manoeuvre.csv is judged against the retraining noise: the
networks' seeds (reports/seeds.json), the filters' top tunings (reports/tuning, scored on this
test set) and bench.json's rerun difference (pipeline.gate.paired_gate). Without it,
this run's metrics.json against the baseline's with params.yaml's `gate.relative` tolerance.
Exit code 1 with a readable table on a regression, 0 otherwise; the table also goes to
reports/gate.md.

The gate moves no alias: log_results sets `challenger` (chosen on validation) and
stages/promote.py moves `champion` when the pull request is merged.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from pipeline import gate
from pipeline.io.canonical import read_dataset, read_split
from pipeline.schema import DataError
from pipeline.settings import from_params
from pipeline.tuning.tune_settings import TuneSettings
from stages.common import ay_nl_of, load_params, run_stage, seed_of, setup_logging

METRICS = Path("reports/metrics.json")
OUT = Path("reports/gate.md")


def _paired(args: argparse.Namespace, params: dict, settings: gate.GateSettings) -> tuple:
    reports = Path(args.metrics).parent
    current = pd.read_csv(reports / "per_manoeuvre.csv")
    names = list(dict.fromkeys(current["estimator"]))
    test = read_dataset(args.data, read_split(args.split)["test"])
    ay_nl = ay_nl_of(params)
    champion = gate.champion_table(args.baseline_models, test, names, ay_nl)
    seeds, bench = (
        json.loads(p.read_text()) if p.exists() else {}
        for p in (reports / "seeds.json", args.bench)
    )
    top_k = from_params(TuneSettings, params.get("tune"), "tune").top_k_validation
    noise = gate.retrain_noise(seeds, bench, args.models, reports / "tuning", test, top_k, ay_nl)
    rows = gate.paired_gate(current, champion, noise, settings, seed_of(params))
    return rows, gate.paired_markdown(rows, settings.confidence, noise.rerun)


def main() -> None:
    log = setup_logging("gate")
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--baseline", required=True, help="a metrics JSON file or a git revision")
    parser.add_argument("--baseline-models", type=Path, help="the champion's models/ (paired)")
    parser.add_argument("--metrics", default=str(METRICS), help="the metrics to judge")
    parser.add_argument("--models", type=Path, default=Path("models"), help="this run's models")
    parser.add_argument("--data", type=Path, default=Path("data/clean"))
    parser.add_argument("--split", type=Path, default=Path("data/split.json"))
    parser.add_argument("--bench", type=Path, default=Path("reports/bench.json"))
    args = parser.parse_args()
    params = load_params()
    settings = from_params(gate.GateSettings, params.get("gate"), "gate")
    current_path = Path(args.metrics)
    if not current_path.exists():
        raise DataError(str(current_path), None, "no metrics to judge: run dvc repro first")
    if args.baseline_models is not None:
        rows, table = _paired(args, params, settings)
        how = f"the champion's models {args.baseline_models} on this test set (paired)"
    else:
        baseline = gate.load_baseline(args.baseline, METRICS)
        rows = gate.compare(json.loads(current_path.read_text()), baseline, settings)
        table, how = gate.markdown_table(rows), f"{args.baseline}'s metrics (unpaired)"
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(f"# Regression gate against {how}\n\n{table}\n")
    print(table)
    regressed = [r for r in rows if r.regressed]
    if regressed:
        log.error("%d KPI(s) regressed against %s", len(regressed), how)
        sys.exit(1)
    log.info("no KPI regressed against %s", how)


if __name__ == "__main__":
    run_stage(main)

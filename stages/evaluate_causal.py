"""evaluate_causal: every estimator on the test set as it would run in a car (the deployable
protocol, pipeline.tuning.causal): the filters as tuned, the networks and hybrids rebuilt by
the causal stages. Writes to --out: kpi_tables.md (the paper's tables under the causal
protocol, the causal-against-zero-phase change after Table 3), findings.md (the paper's claims
decided under it), metrics.json (metrics.json's schema) and protocol.json (the paired changes
against the same estimators under the paper's zero-phase protocol, scored here on the same
manoeuvres, the causal KPIs with their bootstrap intervals and the hybrids' causal differences
from the best other; evaluate reads it into reports/kpi_tables.md and findings.md).

    python -m stages.evaluate_causal --data data/clean --split data/split.json --models models \
        --causal models/causal --out reports/causal_eval
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pipeline.evaluate.causal import evaluate_causal
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.io.canonical import read_dataset, read_split
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.causal import causal_lowpass
from stages.common import PARAMS_FILE, load_params, run_stage, seed_of, setup_logging


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="cleaned manoeuvres")
    parser.add_argument("--split", type=Path, required=True, help="split.json (test ids)")
    parser.add_argument("--models", type=Path, required=True, help="the zero-phase models")
    parser.add_argument("--causal", type=Path, required=True, help="the causal stages' models")
    parser.add_argument("--out", type=Path, required=True, help="where the reports go")
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging("evaluate_causal")
    params = load_params(args.params)
    settings = from_params(EvaluateSettings, params.get("evaluate"), "evaluate")
    lowpass = causal_lowpass(from_params(LowPass, params.get("filter"), "filter"))
    start = time.perf_counter()
    manoeuvres = read_dataset(args.data, read_split(args.split)["test"])
    evaluation = evaluate_causal(
        manoeuvres, args.models, args.causal, settings, lowpass, seed_of(params)
    )
    evaluation.write(args.out)
    rebuilt = ", ".join(evaluation.rebuilt)
    log.info("wrote %s/ in %.1f s (%s)", args.out, time.perf_counter() - start, rebuilt)
    return 0


if __name__ == "__main__":
    run_stage(main)

"""make bench: run every bench/bench_*.py and merge their figures into reports/bench.json.

A figure from an earlier run that this run did not produce is kept, so one script can be rerun
alone (python -m bench bench_filters) without losing the others.
"""

from __future__ import annotations

import importlib
import json
import logging
import sys
import time
from pathlib import Path

OUT = Path("reports/bench.json")


def main(names: list[str]) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s bench %(message)s")
    scripts = names or sorted(p.stem for p in Path(__file__).parent.glob("bench_*.py"))
    figures = json.loads(OUT.read_text()) if OUT.exists() else {}
    for name in scripts:
        start = time.perf_counter()
        logging.info("running %s", name)
        result = importlib.import_module(f"bench.{name}").run()
        logging.info("%s done in %.1f s: %s", name, time.perf_counter() - start, result)
        figures.update(result)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])

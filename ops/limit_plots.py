"""Beta against the reference on chosen manoeuvres, filters before and after a change.

    PYTHONPATH=. ops/python ops/limit_plots.py --clean data/clean --before OLD/models/filters \
        --after models/filters --ids j_turn_040 j_turn_028 j_turn_038 \
        --out reports/plots/limit_before_after.png

One panel per manoeuvre: the reference beta, each filter's estimate from both model folders
(dashed: before), with the after-filters' 95 % interval. Not a DVC stage: it compares two
tunings, which one pipeline state does not hold (docs/filters.md, "The limit").
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pipeline.estimators.filters import load_filter
from pipeline.io.canonical import read_frames
from pipeline.reporting.figures import COLOURS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clean", type=Path, required=True)
    parser.add_argument("--before", type=Path, required=True)
    parser.add_argument("--after", type=Path, required=True)
    parser.add_argument("--ids", nargs="+", required=True)
    parser.add_argument("--filters", nargs="+", default=["ekf", "ekf_tyre"])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    frames = read_frames(args.clean, args.ids)
    fig = Figure(figsize=(6.5 * len(args.ids), 4.5))
    axes = fig.subplots(1, len(args.ids), squeeze=False)[0]
    summary: dict[str, dict[str, float]] = {}
    for ax, mid in zip(axes, args.ids, strict=True):
        frame = frames[mid]
        t = frame["t"].to_numpy() - frame["t"].iloc[0]
        beta = frame["beta"].to_numpy()
        ax.plot(t, np.degrees(beta), color="black", lw=1.6, label="reference")
        for name in args.filters:
            for tag, folder, style in (("before", args.before, "--"), ("after", args.after, "-")):
                out = load_filter(folder / f"{name}.json").predict(frame)
                hat = out["beta_hat"].to_numpy()
                rmse = math.degrees(float(np.sqrt(np.mean((hat - beta) ** 2))))
                summary.setdefault(mid, {})[f"{name}_{tag}"] = rmse
                ax.plot(
                    t,
                    np.degrees(hat),
                    style,
                    color=COLOURS[name],
                    lw=1.1,
                    label=f"{name} {tag} (RMSE {rmse:.2f} deg)",
                )
                if tag == "after":
                    band = 1.96 * out["beta_std"].to_numpy()
                    ax.fill_between(
                        t,
                        np.degrees(hat - band),
                        np.degrees(hat + band),
                        color=COLOURS[name],
                        alpha=0.15,
                        lw=0,
                    )
        ax.set_title(mid)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("beta [deg]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

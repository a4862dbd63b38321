"""The walker's fall curve as a picture (`fall_spread.py`'s JSON): the fall rate of the
policy alone on its training segments against the kick σ of their starts' root velocity,
with the Wilson 95 % intervals, one line per run; and the share that ends within 0.2 m
of the goal.

    python benchmarks/fall_spread_plot.py runs/biped_def/fall_spread.json:"3 x 250, default" \\
        runs/biped_l6k/fall_spread.json:"6 x 250, kicked=4, decayed step" --out docs/biped_falls.png

Each argument is `path[:label]` (the label defaults to the run folder's name).
"""

from __future__ import annotations

import argparse
import json
import pathlib


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="fall_spread JSON files, each as path[:label]")
    ap.add_argument("--out", default="docs/biped_falls.png")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_fall, ax_goal) = plt.subplots(1, 2, figsize=(11, 4.2))
    for j, item in enumerate(args.results):
        path, _, label = item.partition(":")
        result = json.loads(pathlib.Path(path).read_text())
        rows = sorted(result["rows"], key=lambda r: r["sigma"])
        label = label or pathlib.Path(path).parent.name
        sigma = np.array([r["sigma"] for r in rows])
        for ax, key in ((ax_fall, "fall_rate"), (ax_goal, "reached_rate")):
            rate = np.array([r[key] for r in rows])
            lo, hi = np.array([r[key + "_95"] for r in rows]).T
            ax.plot(sigma, rate, "o-", color=f"C{j}", label=label)
            ax.fill_between(sigma, lo, hi, color=f"C{j}", alpha=0.15, lw=0)
    ax_fall.axhline(0.1, color="k", lw=0.8, ls=":", label="issue 27's bar (10 % falls)")
    ax_fall.set_ylabel("falls (share of executions, 95 % interval)")
    ax_goal.set_ylabel("ends within 0.2 m of the goal")
    for ax in (ax_fall, ax_goal):
        ax.set_xlabel("kick of the start's root horizontal velocity σ (m/s)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    ax_fall.legend(fontsize=8, loc="lower right")
    fig.suptitle("the policy alone on its training segments (T = 1 execution), kicked starts", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

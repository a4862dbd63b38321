"""The feedback ladder as a picture (`feedback_ladder.py`'s JSON): each rung's median
final distance to the goal and, for walkers, its fall rate, undisturbed and kicked, one
panel per run.

    python benchmarks/feedback_ladder_plot.py runs/lad_biped/feedback_ladder_mpc.json \\
        runs/lad_swimmer/feedback_ladder.json --out docs/feedback_ladder.png
"""

from __future__ import annotations

import argparse
import json
import pathlib


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="feedback_ladder JSON files")
    ap.add_argument("--out", default="docs/feedback_ladder.png")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(args.results), figsize=(6.5 * len(args.results), 4.8), squeeze=False)
    for ax, path in zip(axes[0], args.results):
        result = json.loads(pathlib.Path(path).read_text())
        ladder = result["ladder"]
        names = [k.split(": ", 1)[1] for k in ladder if k.startswith("undisturbed")]
        y = np.arange(len(names))
        for j, (label, offset) in enumerate((("undisturbed", -0.2), ("kick", 0.2))):
            rows = [next((v for k, v in ladder.items() if k.startswith(label) and k.endswith(n)), None) for n in names]
            vals = [r["final_distance_median"] if r else np.nan for r in rows]
            bars = ax.barh(y + offset, np.minimum(vals, 2.0), height=0.38, color=("C0", "C3")[j],
                           label=f"{label} (final distance, capped at 2 m)")
            for b, r in zip(bars, rows):
                if r and r.get("fall_rate") is not None:
                    ax.text(b.get_width() + 0.02, b.get_y() + b.get_height() / 2, f"falls {r['fall_rate']:.2f}",
                            va="center", fontsize=7)
        ax.set_yticks(y, names, fontsize=8)
        ax.invert_yaxis()
        ax.axvline(0.2, color="k", lw=0.8, ls=":")
        ax.set_xlabel("median distance to the goal at the end of the segment (m)")
        ax.set_title(f"{pathlib.Path(path).parent.name}: {result['n_segments']} training segments", fontsize=9)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

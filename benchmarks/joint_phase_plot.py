"""The joint phase of several cio-train runs side by side: coupling cost, training error and
CIO cost against the outer step, one line per run (read from each run's metrics.jsonl).

Used for the scaling curve (docs/experiments.md §17): at 512 segments the coupling cost and
the training error rise during the joint phase instead of falling as they do up to 128.

    python benchmarks/joint_phase_plot.py docs/joint_phase_swimmer.png \\
        16=runs/curve_swimmer/trials_0004/train 512=runs/curve_swimmer/trials_0128/train
"""

from __future__ import annotations

import argparse
import json
import pathlib


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="the picture to write (.png)")
    ap.add_argument("runs", nargs="+", help="label=run_dir (a cio-train output folder)")
    ap.add_argument("--start", type=int, default=151, help="first outer step shown (the swimmer's joint phase starts at 151)")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    panels = (("coupling_cost_mean", "coupling cost (mean over tasks)"),
              ("train_error", "training error (noiseless)"), ("cio_cost_mean", "CIO cost (mean over tasks)"))
    for spec in args.runs:
        label, _, folder = spec.partition("=")
        path = pathlib.Path(folder) / "metrics.jsonl"
        if not path.is_file():
            raise SystemExit(f"{path}: no metrics.jsonl (expected a cio-train output folder)")
        rows = [json.loads(line) for line in path.read_text().splitlines() if line]
        rows = [r for r in rows if r["iteration"] >= args.start]
        for a, (key, _) in zip(ax, panels):
            a.plot([r["iteration"] for r in rows], [r[key] for r in rows], lw=1.2, label=label)
    for a, (_, title) in zip(ax, panels):
        a.set_yscale("log")
        a.set_xlabel("outer step")
        a.set_title(title, fontsize=9)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

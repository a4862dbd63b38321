"""The kicked draws' curve as a picture (`phase_refit.py`'s JSON, one file per number of
fitted draws): the held-out draw's label error and the falls from new kick directions
against the kicked draws fitted.

    python benchmarks/phase_refit_plot.py runs/biped_ib/phase_refit_draws{0,1,3,7,11}.json --out docs/kicked_draws_curve.png
"""

from __future__ import annotations

import argparse
import json
import pathlib


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="phase_refit JSON files, one per number of fitted draws")
    ap.add_argument("--variant", default="plain")
    ap.add_argument("--out", default="docs/kicked_draws_curve.png")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = []
    for path in args.results:
        result = json.loads(pathlib.Path(path).read_text())
        row = next(r for r in result["rows"] if r["variant"] == args.variant)
        points.append((result["kicked_draws_fitted"], row))
    points.sort(key=lambda p: p[0])
    draws = [d for d, _ in points]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    left.plot(draws, [r["train_error"] for _, r in points], "o-", label="train error")
    left.plot(draws, [r["held_out_error"] for _, r in points], "o-", label="held-out draw's error")
    left.set_yscale("log")
    left.set_xlabel("kicked draws fitted (16 segments each, 0.1 m/s)")
    left.set_ylabel("mean squared label error")
    left.legend()
    for case, style in (("new kicks 0.1", "o-"), ("new kicks 0.05", "s--"), ("own kicks 0.1", "^:"),
                        ("exact starts", "d-.")):
        right.plot(draws, [100 * r[case]["falls"] / r[case]["executions"] for _, r in points], style, label=case)
    right.set_xlabel("kicked draws fitted")
    right.set_ylabel("falls (%)")
    right.set_ylim(0, 100)
    right.legend()
    fig.suptitle(f"{result['checkpoint']}: the phase's first fit, refitted ({args.variant})")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

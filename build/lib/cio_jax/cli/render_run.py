"""`python -m cio_jax.cli.render_run RUN_DIR [OUT] [--tasks 4]`: re-render the video of
a cio-optimize run from its trajectories.npz (e.g. after changing the scene)."""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=pathlib.Path)
    ap.add_argument("out", nargs="?", default=None, help="output .gif/.mp4 (default: RUN_DIR/<character>.gif)")
    ap.add_argument("--tasks", type=int, default=4)
    args = ap.parse_args()
    from cio_jax.model import render
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import spec_by_name

    meta = json.loads((args.run_dir / "metrics.json").read_text())
    z = np.load(args.run_dir / "trajectories.npz")
    ch = load_character(spec_by_name(meta["character"]))
    frames = render.render_trajectories(ch, z["q"], z["goal"], args.tasks, forces=z["f"])
    out = args.out or str(args.run_dir / f"{ch.name}.gif")
    print(render.save_video(frames, out, fps=1.0 / ch.dt))


if __name__ == "__main__":
    main()

"""What the benchmarks that analyse a trained run share: their command line (a checkpoint
and `--out`), float64 JAX with the persistent compilation cache, the run reloaded
(`cio_jax.config.build.load_run`), and the JSON result written next to the checkpoint."""

from __future__ import annotations

import argparse
import json
import pathlib


def parser(doc: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--out", default=None, help="JSON path (default: next to the checkpoint)")
    return ap


def load(args):
    """(cfg, setup, execution config, state, meta) of `args.checkpoint`, JAX configured first."""
    from cio_jax.config.runtime import configure_jax

    configure_jax(True, "~/.cache/cio_jax/jit")
    from cio_jax.config.build import load_run

    return load_run(args.checkpoint)


def write(args, name: str, result: dict) -> None:
    out = pathlib.Path(args.out) if args.out else pathlib.Path(args.checkpoint).parent / name
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")

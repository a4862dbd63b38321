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


def add_size_argument(ap: argparse.ArgumentParser) -> None:
    """`--size LxH`: the fitted networks' hidden layers × units (default: the run's)."""
    ap.add_argument("--size", default=None, help="LxH: hidden layers x units of the fitted networks (default: the run's)")


def sized(setup, size: str | None):
    """(the run's setup with its policy network `size` = "LxH" (None: as it is), "LxH")."""
    import dataclasses

    if size:
        try:
            layers, hidden = (int(v) for v in size.lower().split("x"))
        except ValueError:
            raise SystemExit(f"--size: LxH, e.g. 6x250, got {size!r}") from None
        pconfig = dataclasses.replace(setup.config.policy, layers=layers, hidden=hidden)
        setup = dataclasses.replace(setup, config=dataclasses.replace(setup.config, policy=pconfig))
    return setup, f"{setup.config.policy.layers}x{setup.config.policy.hidden}"


def param_rows(params, rows):
    """Task parameters (`outer.task_params`) restricted to the segments `rows` (the shared
    parts, axis None in `outer.PARAM_AXES`, kept)."""
    import jax

    from cio_jax.joint import outer

    return jax.tree.map(lambda ax, sub: sub if ax is None else jax.tree.map(lambda a: a[rows], sub),
                        outer.PARAM_AXES, params, is_leaf=lambda v: v is None)


def first_segments(state, params, k: int | None):
    """The run's state and task parameters restricted to its first k segments (all: None)."""
    import jax
    import jax.numpy as jnp

    if not k:
        return state, params
    keep = jnp.arange(min(k, state.x.q.shape[0]))
    state = state._replace(x=jax.tree.map(lambda a: a[keep], state.x), gains=state.gains[keep])
    return state, param_rows(params, keep)


def add_test_case_arguments(ap: argparse.ArgumentParser) -> None:
    """`--test-cases` and `--eval-seed`: cio-eval's held-out test cases (its seed 1 by default)."""
    ap.add_argument("--test-cases", type=int, default=50)
    ap.add_argument("--eval-seed", type=int, default=1, help="cio-eval's seed: its held-out test cases")


def held_out_cases(args, cfg, ch, steps: int, switch_step: int):
    """cio-eval's test cases of `args.eval_seed` (the same draws as `cio-eval seed=…`)."""
    import jax

    from cio_jax.evaluation import evaluate

    return evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(args.eval_seed), 7919), args.test_cases,
                                    steps, switch_step, cfg.distance, cfg.max_heading_offset_deg)

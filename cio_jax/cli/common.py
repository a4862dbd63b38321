"""Shared CLI plumbing: JAX setup, config → library objects, JSON output."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from typing import Any

import jax


def configure_jax(x64: bool, cache_dir: str | None) -> None:
    jax.config.update("jax_enable_x64", bool(x64))
    if cache_dir:
        path = os.path.expanduser(str(cache_dir))
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def build_weights(overrides: dict[str, Any] | None):
    from cio_jax.costs import CostWeights

    overrides = dict(overrides or {})
    known = {f.name for f in dataclasses.fields(CostWeights)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"weights: unknown field(s) {unknown}; the weights are {sorted(known)}")
    return CostWeights(**{k: float(v) for k, v in overrides.items()}).validate()


def write_json(path: pathlib.Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=2, allow_nan=False, default=float) + "\n")


def require(cond: bool, message: str) -> None:
    if not cond:
        raise SystemExit(f"config error: {message}")


CONFIG_DIR = str(pathlib.Path(__file__).resolve().parents[2] / "experiments")


def hydra_entry(config_name: str, run):
    """A console-script `main()` for `run(cfg, out_dir)` with the Hydra config
    `experiments/<config_name>.yaml`; the run dir is Hydra's output dir."""
    import sys

    import hydra

    @hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name=config_name)
    def _main(cfg) -> None:
        out_dir = pathlib.Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        run(cfg, out_dir)

    def main() -> None:
        sys.exit(_main())

    return main

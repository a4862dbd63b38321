"""Shared CLI plumbing: the Hydra entry point, quiet logs, JSON output, config errors."""

from __future__ import annotations

import json
import logging
import os
import pathlib
import sys
import warnings
from typing import Any

CONFIG_PATH = "pkg://cio_jax.experiments"


def write_json(path: pathlib.Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=2, allow_nan=False, default=float) + "\n")


def require(cond: bool, message: str) -> None:
    if not cond:
        raise SystemExit(f"config error: {message}")


def _quiet_libraries(out_dir: pathlib.Path) -> None:
    """Other libraries' INFO logs and warnings go to <run dir>/libraries.log, not the terminal."""
    handler = logging.FileHandler(out_dir / "libraries.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(message)s"))
    for name in ("jax", "jax._src", "absl", "mujoco", "flax", "orbax", "etils"):
        lib = logging.getLogger(name)
        lib.handlers[:] = [handler]
        lib.propagate = False
        lib.setLevel(logging.INFO)
    # libraries that log through the root logger (MJX's "Using JAX default device", once per
    # model put on the device): INFO to the file only, warnings still on the terminal
    root = logging.getLogger()
    for h in root.handlers:
        if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler):
            h.setLevel(logging.WARNING)
    root.addHandler(handler)
    logging.captureWarnings(True)
    warnings_logger = logging.getLogger("py.warnings")
    warnings_logger.handlers[:] = [handler]
    warnings_logger.propagate = False
    warnings.simplefilter("default")


def hydra_entry(config_name: str, run):
    """A console-script `main()` for `run(cfg, out_dir)` with the Hydra config
    `experiments/<config_name>.yaml` (schema: `cio_jax.config.schema`); the run dir is
    Hydra's output dir. Config errors end the run with one line that names the field."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

    def main() -> None:
        import hydra

        from cio_jax.config import schema
        from cio_jax.config.build import ConfigError
        from cio_jax.joint.checkpoint import CheckpointError

        message = schema.removed_override(sys.argv[1:])
        if message:
            raise SystemExit(f"config error: {message}")
        try:
            sys.argv[1:] = schema.with_kind_experiment(sys.argv[1:])
        except ValueError as e:  # a spec file that cannot be read, or an unknown kind
            raise SystemExit(f"config error: {e}") from None
        schema.register()

        @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name=config_name)
        def _main(cfg) -> None:
            out_dir = pathlib.Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
            out_dir.mkdir(parents=True, exist_ok=True)
            _quiet_libraries(out_dir)
            try:
                run(cfg, out_dir)
            except ConfigError as e:
                raise SystemExit(f"config error: {e}") from None
            except CheckpointError as e:
                raise SystemExit(f"checkpoint error: {e}") from None

        sys.exit(_main())

    return main

"""JAX runtime set-up: precision and the persistent compilation cache.

Compiling the trajectory optimiser and the outer step takes minutes on a small CPU; the
persistent cache keeps the compiled programs on disk, so the second run of the same
shapes starts in seconds. The CLI turns it on from its `compilation_cache` setting;
library users call `enable_compilation_cache()` (or `cio_jax.enable_compilation_cache`).
The environment variable CIO_JAX_JIT_CACHE overrides the folder; `off` disables it.
"""

from __future__ import annotations

import os

DEFAULT_CACHE = "~/.cache/cio_jax/jit"
ENV_CACHE = "CIO_JAX_JIT_CACHE"


def enable_compilation_cache(path: str | None = None, min_compile_time_s: float = 1.0) -> str | None:
    """Turn JAX's persistent compilation cache on in `path` (default: $CIO_JAX_JIT_CACHE,
    else ~/.cache/cio_jax/jit); returns the folder, or None when it is off
    (CIO_JAX_JIT_CACHE=off or path="off"). Programs that compile in under
    `min_compile_time_s` are not stored."""
    import jax

    chosen = os.environ.get(ENV_CACHE) or path or DEFAULT_CACHE
    if str(chosen).lower() in ("off", "none", "null", ""):
        return None
    folder = os.path.expanduser(str(chosen))
    os.makedirs(folder, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    return folder


def configure_jax(x64: bool, cache_dir: str | None) -> None:
    """Precision (float64 when `x64`) and the persistent cache (`cache_dir`; None: off)."""
    import jax

    jax.config.update("jax_enable_x64", bool(x64))
    if cache_dir:
        enable_compilation_cache(str(cache_dir))

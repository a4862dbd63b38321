"""JAX runtime set-up: precision and the persistent compilation cache.

Compiling the trajectory optimiser and the outer step takes minutes on a small CPU; the
persistent cache keeps the compiled programs on disk, so the second run of the same
shapes starts in seconds. The CLI turns it on from its `compilation_cache` setting;
library users call `enable_compilation_cache()` (or `cio_jax.enable_compilation_cache`).
The folder: an explicit one (the argument, or `compilation_cache=<dir>` on the command
line) first, else the environment variable CIO_JAX_JIT_CACHE, else ~/.cache/cio_jax/jit;
`off` (as the argument or the variable) disables it.
"""

from __future__ import annotations

import os

DEFAULT_CACHE = "~/.cache/cio_jax/jit"
ENV_CACHE = "CIO_JAX_JIT_CACHE"
# the CLI settings' default `compilation_cache`: the variable when it is set, else the
# default folder (an OmegaConf interpolation, so a command-line value replaces it)
CLI_CACHE = "${oc.env:" + ENV_CACHE + ",'" + DEFAULT_CACHE + "'}"


def cache_folder(path: str | None = None) -> str | None:
    """The cache folder `enable_compilation_cache(path)` uses: `path` when given, else
    $CIO_JAX_JIT_CACHE, else ~/.cache/cio_jax/jit (user folders expanded); None for off."""
    chosen = path if path is not None else (os.environ.get(ENV_CACHE) or DEFAULT_CACHE)
    if str(chosen).lower() in ("off", "none", "null", ""):
        return None
    return os.path.expanduser(str(chosen))


def enable_compilation_cache(path: str | None = None, min_compile_time_s: float = 1.0) -> str | None:
    """Turn JAX's persistent compilation cache on in `path`; without one (None), in
    $CIO_JAX_JIT_CACHE, else ~/.cache/cio_jax/jit. A given `path` wins over the variable.
    Returns the folder, or None when the cache is off (path="off", or no path and
    CIO_JAX_JIT_CACHE=off). Programs that compile in under `min_compile_time_s` are not
    stored."""
    import jax

    folder = cache_folder(path)
    if folder is None:
        return None
    os.makedirs(folder, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    return folder


def configure_jax(x64: bool, cache_dir: str | None) -> None:
    """A multi-process run joined when $CIO_JAX_DISTRIBUTED is set (`devices.initialize_distributed`),
    precision (float64 when `x64`) and the persistent cache (`cache_dir`; None: off)."""
    import jax

    from cio_jax import devices

    devices.initialize_distributed()
    jax.config.update("jax_enable_x64", bool(x64))
    if cache_dir:
        enable_compilation_cache(str(cache_dir))

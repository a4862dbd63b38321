"""cio_jax: contact-invariant trajectory optimisation and policy learning on MJX."""

import os as _os

# Offscreen rendering on headless machines: MuJoCo picks its GL backend at import time.
_os.environ.setdefault("MUJOCO_GL", "egl")

# XLA's Eigen pool single-threaded (set while chasing a hang of the outer step whose real
# cause was concurrent batched LAPACK calls, see banded.spd_solve; kept so compiled
# programs and the persistent cache stay the same). Must be set before JAX creates its
# CPU backend.
_FLAG = "--xla_cpu_multi_thread_eigen=false"
if _FLAG.split("=")[0] not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

__version__ = "0.1.0"

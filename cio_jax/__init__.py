"""cio_jax: contact-invariant trajectory optimisation and policy learning on MJX."""

import os as _os

# Offscreen rendering on headless machines: MuJoCo picks its GL backend at import time.
_os.environ.setdefault("MUJOCO_GL", "egl")

# XLA's CPU runtime can wedge its multi-threaded Eigen pool on large vmapped graphs (seen
# here: the compiled outer step hung after a few calls, every thread parked on a futex;
# the flag is the known workaround). Must be set before JAX creates its CPU backend.
_FLAG = "--xla_cpu_multi_thread_eigen=false"
if _FLAG.split("=")[0] not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

__version__ = "0.1.0"

"""cio_jax: contact-invariant trajectory optimisation and policy learning on MJX."""

import os as _os

# Offscreen rendering on headless machines: MuJoCo picks its GL backend at import time.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

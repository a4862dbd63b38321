"""cio_jax: contact-invariant trajectory optimisation and policy learning on MJX."""

__version__ = "0.1.0"

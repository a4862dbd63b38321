"""Settings: the CLI's schema (`schema.py`, registered with Hydra's ConfigStore), the one
validation helper set (`checks.py`), config → library objects (`build.py`) and the JAX
runtime set-up (`runtime.py`). The YAML files of the experiments live in the top-level
`experiments/` folder, installed as the package `cio_jax.experiments`."""

"""The experiment configs (YAML), installed as the package `cio_jax.experiments`.

The defaults of every setting are in `cio_jax/config/schema.py`; these files override
them per character (`experiment/`), per training budget (`training/`) and per ablation
(`ablation/`)."""

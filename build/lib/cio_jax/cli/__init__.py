"""Hydra entry points (the only place that reads configs)."""

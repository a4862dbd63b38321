"""Validation helpers: every setting is checked once, at the boundary (`validate()` of a
config dataclass, called by `make_setup` and the CLI), with a message that names the
field and the allowed values. Each raises `ConfigError` (a ValueError).

On the ground floor of the package (it imports nothing of cio_jax): the library's config
dataclasses in `cio/`, `joint/`, `execution/` and `evaluation/` use these, and so do
`config/` and `cli/`, which sit above them (`config.build` re-exports `ConfigError`)."""

from __future__ import annotations

import operator
from collections.abc import Iterable
from typing import Any


class ConfigError(ValueError):
    """A setting with a value outside its allowed ones (the message names both)."""


def at_least(name: str, value: Any, minimum: int, alternative: str = "", unit: str = "") -> int:
    """An integer (a Python or NumPy integer, not a bool) >= minimum, as `int`;
    `alternative` names another allowed value ("null (…) or "), `unit` follows the bound."""
    try:
        if isinstance(value, bool):
            raise TypeError
        number = operator.index(value)
    except TypeError:
        number = None
    if number is None or number < minimum:
        raise ConfigError(f"{name}: must be {alternative}an integer >= {minimum}{unit}, got {value!r}")
    return number


def non_negative(name: str, value: Any) -> float:
    """A finite number >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
        raise ConfigError(f"{name}: must be a finite number >= 0, got {value!r}")
    return value


def positive(name: str, value: Any) -> float:
    """A finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < float("inf"):
        raise ConfigError(f"{name}: must be a finite number > 0, got {value!r}")
    return value


def in_interval(name: str, value: Any, low: float, high: float) -> float:
    """low < value <= high."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low < value <= high:
        raise ConfigError(f"{name}: must be in ({low:g}, {high:g}], got {value!r}")
    return value


def in_choices(name: str, value: Any, choices: Iterable[Any]) -> Any:
    choices = tuple(choices)
    if value not in choices:
        allowed = " or ".join(repr(c) for c in choices)
        raise ConfigError(f"{name}: must be {allowed}, got {value!r}")
    return value

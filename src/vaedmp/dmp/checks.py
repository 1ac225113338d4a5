"""Validation of config values: the one style every config of ``dmp`` and ``models`` uses.

Each helper raises :class:`~vaedmp.errors.ConfigError` naming the key, the value and what was
expected; it returns nothing. Booleans are not numbers here (``True`` is no valid ``n_basis``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

from vaedmp.errors import ConfigError


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(key: str, value: object, minimum: int = 1) -> None:
    """Raise ConfigError unless ``value`` is an integer (a NumPy one too) >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigError(key, value, f"an integer >= {minimum}")


def check_positive(key: str, value: object, *, allow_zero: bool = False) -> None:
    """Raise ConfigError unless ``value`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    ok = _is_number(value) and math.isfinite(value)  # type: ignore[arg-type]
    if ok:
        ok = value >= 0 if allow_zero else value > 0  # type: ignore[operator]
    if not ok:
        raise ConfigError(
            key, value, "a non-negative number" if allow_zero else "a positive number"
        )


def check_optional_positive(key: str, value: object) -> None:
    """Raise ConfigError unless ``value`` is None or a finite number > 0."""
    if value is not None:
        check_positive(key, value)


def check_choice(key: str, value: object, choices: Iterable[str]) -> None:
    """Raise ConfigError unless ``value`` is one of ``choices`` (e.g. ``get_args`` of a Literal)."""
    options = tuple(choices)
    if value not in options:
        raise ConfigError(key, value, "one of " + ", ".join(repr(c) for c in options))


def check_bool(key: str, value: object) -> None:
    """Raise ConfigError unless ``value`` is True or False."""
    if not isinstance(value, bool):
        raise ConfigError(key, value, "true or false")

"""Validation of constructor arguments: one-line ValueError messages that name the fix."""

import math


def number(owner, name, value):
    """Return ``value`` as a finite float or raise ValueError naming ``owner`` and ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}: {name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{owner}: {name} must be finite, got {value!r}")
    return x


def positive(owner, name, value, unit=""):
    """Return ``value`` as a float; raise ValueError unless it is finite and > 0."""
    x = number(owner, name, value)
    if x <= 0.0:
        raise ValueError(f"{owner}: {name} must be > 0{_u(unit)}, got {x:g}")
    return x


def nonnegative(owner, name, value, unit=""):
    """Return ``value`` as a float; raise ValueError unless it is finite and >= 0."""
    x = number(owner, name, value)
    if x < 0.0:
        raise ValueError(f"{owner}: {name} must be >= 0{_u(unit)}, got {x:g}")
    return x


def between(owner, name, value, lo, hi):
    """Return ``value`` as a float; raise ValueError unless lo <= value <= hi."""
    x = number(owner, name, value)
    if not lo <= x <= hi:
        raise ValueError(f"{owner}: {name} must be in [{lo:g}, {hi:g}], got {x:g}")
    return x


def _u(unit):
    return f" {unit}" if unit else ""

"""Exceptions of the physics core.

Each subclasses the built-in it refines, so callers may catch either.
"""

import numpy as np


class FlexmechError(Exception):
    """Base class of every error raised by flexmech_ros."""


class ConfigurationError(FlexmechError, ValueError):
    """A mechanism description or a parameter is invalid."""


class AssemblyError(FlexmechError, ValueError):
    """The equivalent rigid-link system cannot be assembled at the given q."""


class SingularERLSError(FlexmechError, ValueError):
    """The ERLS choice is singular (S0 of eq. (15) is not invertible)."""


class OutOfRangeError(FlexmechError, ValueError):
    """A configuration lies outside the tabulated range of a chart."""


class IntegrationError(FlexmechError, RuntimeError):
    """A time integration diverged."""


class NonFiniteError(FlexmechError, ValueError):
    """A state, input or parameter holds NaN or infinity."""


def require_finite(name, value):
    """Return ``value`` as a float array; raise when it holds NaN or infinity."""
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _number(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise ConfigurationError(f"{name} must be finite, got {value!r}")
    return v


def require_positive(name, value):
    """Return ``float(value)`` or raise when it is not a finite positive number."""
    v = _number(name, value)
    if not v > 0.0:
        raise ConfigurationError(f"{name} must be finite and > 0, got {value!r}")
    return v


def require_nonnegative(name, value):
    """Return ``float(value)`` or raise when it is negative or not finite."""
    v = _number(name, value)
    if not v >= 0.0:
        raise ConfigurationError(f"{name} must be finite and >= 0, got {value!r}")
    return v

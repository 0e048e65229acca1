"""Argument checks shared by every config and constructor: one wording for bad input.

    check_int("headings", k, low=1)                       -> int, or TypeError / ValueError
    check_bool("parallel", flag)                          -> bool (not a truthy "no")
    check_real("sigma", s, low=0, low_open=True, unit="m") -> float
    real_array(scan, "scan must be a numeric array of shape (720,)") -> float64 array
    check_rng(seed)                                       -> np.random.Generator

Wrong types raise ``TypeError`` and out-of-range values ``ValueError``; both messages name
the argument, what was expected and what was given. ``bool`` is refused for numbers:
``door=True`` is a mistake, not a width of 1. Numpy scalars and 0-d arrays are numbers.
"""

from __future__ import annotations

import decimal
import math
import numbers

import numpy as np

__all__ = ["check_bool", "check_int", "check_real", "real_array", "real_vector", "yaml_number"]


def _range(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low}"
    if high is not None:
        return f"{'<' if high_open else '<='} {high}"
    return ""


def _scalar(value: object) -> object:
    # A 0-d array (a value read back with np.load) is a number too.
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "biuf":
        return value.item()
    return value


def check_int(name: str, value: object, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an ``int`` in ``[low, high]`` (either end optional)."""
    value = _scalar(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{name} must be an integer {_range(low, high, False, False)}, got {value!r}")
    return int(value)


def check_bool(name: str, value: object) -> bool:
    """``value`` as a ``bool``: ``True``/``False`` (numpy's too), not a truthy string
    (``"no"`` is true to Python, and to :func:`bool`)."""
    value = _scalar(value)
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
    return bool(value)


def real_vector(value: object, size: int, expected: str) -> tuple[float, ...]:
    """``value`` as ``size`` finite floats (a sequence or an array of real numbers: not
    text, whose characters numpy would read as digits, a set or a dict), or a ``ValueError``
    "``expected``, got ..." (poses, origins and odometry come from configs and the CLI as
    often as from code: one kind of error)."""
    try:
        arr = real_array(value, expected)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (size,):
        raise ValueError(f"{expected}, got {value!r}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{expected}, finite ones, got {value!r}")
    return tuple(arr.tolist())


def check_real(name: str, value: object, low: float | None = None, high: float | None = None, *,
               low_open: bool = False, high_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite ``float`` within ``low`` / ``high`` (open ends on request)."""
    what = f"a number{f' of {unit}' if unit else ''}"
    value = _scalar(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be {what}, got {type(value).__name__} {value!r}")
    try:
        v = float(value)
    except OverflowError:   # an int (or Fraction) beyond float64: out of range, not a crash
        v = math.inf
    ok = math.isfinite(v)
    if ok and low is not None:
        ok = v > low if low_open else v >= low
    if ok and high is not None:
        ok = v < high if high_open else v <= high
    if not ok:
        bounds = _range(low, high, low_open, high_open)
        raise ValueError(f"{name} must be a finite number{f' of {unit}' if unit else ''}"
                         f"{f' {bounds}' if bounds else ''}, got {value!r}")
    return v


def yaml_number(value: object) -> float | None:
    """A YAML scalar as a finite float when it is a number: a parsed int or float (not a
    bool), or numeric text (PyYAML reads YAML 1.1, where ``1e-3`` without a dot is a
    string, while yaml-cpp and YAML 1.2 read it as a number); None otherwise."""
    value = _scalar(value)
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
        return None
    try:
        v = float(value)
    except (ValueError, OverflowError):     # OverflowError: an int literal beyond float64
        return None
    return v if math.isfinite(v) else None


def real_array(value: object, expected: str) -> np.ndarray:
    """``value`` as a float64 array, or a ``TypeError`` "``expected``, got ..." when it is not
    real numbers: complex values (numpy would drop the imaginary part with a warning),
    text (``np.asarray(["1.0"], float)`` parses it), dates, ragged lists, None. A tensor
    that records gradients (torch's ``requires_grad``) is taken detached: its values. A
    masked array with masked entries is refused (asarray would read the values under the
    mask as data); one with nothing masked is its values."""
    if isinstance(value, np.ma.MaskedArray) and np.ma.is_masked(value):
        raise TypeError(f"{expected}, got a masked array with {int(np.ma.count_masked(value))} masked "
                        f"entries: fill them first (e.g. .filled(-1.0) for a scan's bins without a return)")
    try:
        raw = np.asarray(value)
        if raw.dtype.kind in "biuf" or (raw.dtype.kind == "O" and    # e.g. ints beside numpy floats
                                        all(isinstance(v, (numbers.Real, decimal.Decimal)) for v in raw.flat)):
            return raw.astype(np.float64, copy=False)
    except OverflowError:
        raise ValueError(f"{expected}, got numbers beyond the float64 range") from None
    except RuntimeError:    # torch: "Can't call numpy() on Tensor that requires grad"
        detach = getattr(value, "detach", None)     # duck-typed: no torch import here
        if not (callable(detach) and getattr(value, "requires_grad", False)):
            raise
        return real_array(detach(), expected)
    except (TypeError, ValueError):
        pass
    else:
        raise TypeError(f"{expected}, got {type(value).__name__} of dtype {raw.dtype}")
    raise TypeError(f"{expected}, got {type(value).__name__}") from None


def check_rng(seed: object, name: str = "seed") -> np.random.Generator:
    """``seed`` as a Generator, as ``np.random.default_rng`` takes it (an int >= 0, a
    SeedSequence, a BitGenerator, a Generator, returned as it is, or None), with numpy's
    own errors ("expected non-negative integer" for -1) named, and ``True`` refused."""
    if seed is not None and not isinstance(seed, (np.random.Generator, np.random.SeedSequence,
                                                  np.random.BitGenerator)):
        check_int(name, seed, 0)
    return np.random.default_rng(seed)

"""Argument checks shared by the public API: each raises InvalidInputError saying what was expected."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from armopt.errors import InvalidInputError


def as_float_array(value: object, name: str, shape: Sequence[int | None]) -> np.ndarray:
    """Convert ``value`` to a finite float64 array of the given shape (``None`` = any length).

    Raises:
        InvalidInputError: if it cannot be converted, has another shape, or holds NaN/inf.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric with shape {_fmt(shape)}; got {value!r:.80}") from exc
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise InvalidInputError(f"{name} must have shape {_fmt(shape)}; got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} must be finite; it contains NaN or inf")
    return arr


def as_float_list(value: object, name: str, n: int) -> list[float]:
    """``value`` as ``n`` finite Python floats: :func:`as_float_array` with a fast path for the short
    lists of a pose or a size (a scene of obstacles has a few per obstacle)."""
    if isinstance(value, list | tuple) and len(value) == n:
        try:
            out = [float(v) for v in value]
        except (TypeError, ValueError):
            out = None
        if out is not None and all(map(math.isfinite, out)):
            return out
    return as_float_array(value, name, (n,)).tolist()


def as_positive_vector(value: object, name: str, n: int) -> np.ndarray:
    """A length-``n`` vector of finite, strictly positive numbers (a scalar is broadcast)."""
    arr = np.asarray(value, dtype=float) if np.isscalar(value) else value
    if isinstance(arr, np.ndarray) and arr.ndim == 0:
        arr = np.full(n, float(arr))
    out = as_float_array(arr, name, (n,))
    if np.any(out <= 0):
        raise InvalidInputError(f"{name} must be > 0 for every joint; got {out.tolist()}")
    return out


def positive_float(value: object, name: str, *, allow_zero: bool = False) -> float:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a number; got {value!r}") from exc
    if not np.isfinite(out) or out < 0 or (out == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError(f"{name} must be a finite number {bound}; got {value!r}")
    return out


def check_robot(robot: object) -> None:
    """InvalidInputError unless ``robot`` is an :class:`armopt.Robot`."""
    from armopt.robot import Robot

    if not isinstance(robot, Robot):
        raise InvalidInputError(
            f"robot must be an armopt.Robot (armopt.Robot.from_urdf(path) or armopt.load_robot(...)); got {type(robot).__name__}"
        )


def _fmt(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("k" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"

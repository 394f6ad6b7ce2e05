"""Trapezoidal (accelerate–cruise–brake) profiles, all joints starting and stopping together."""

from __future__ import annotations

from enum import Enum

import numpy as np

from armopt._validate import as_float_array
from armopt.errors import InvalidInputError
from armopt.timing.trajectory import TimedTrajectory, check_limits, check_waypoints


class Sync(str, Enum):
    """How the joints of one move are synchronized.

    TIME: every joint gets its own profile of the common duration (the slowest joint's time-optimal
        one); the others take the smallest acceleration that fits, so their peak velocity and
        acceleration are lower. The joint-space path is *not* the straight segment q0 → q1.
    PHASE: one profile s(t) shared by all joints, q = q0 + s(t)(q1 − q0): the motion stays on the
        straight joint-space segment (what a collision-checked segment needs); its duration is the
        time-optimal one along that segment, which can exceed the slowest joint's own.
    """

    TIME = "time"
    PHASE = "phase"


def profile_duration(distance: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> np.ndarray:
    """Time-optimal rest-to-rest duration [s] per joint: trapezoid, or triangle when D < v²/a."""
    D = np.abs(distance)
    trapezoid = D >= vmax**2 / amax
    return np.where(trapezoid, D / vmax + vmax / amax, 2.0 * np.sqrt(D / amax))


def trapezoidal(q0: object, q1: object, vmax: object, amax: object, *, sync: Sync | str = Sync.TIME) -> TimedTrajectory:
    """Rest-to-rest move q0 → q1 within per-joint velocity and acceleration limits.

    Args:
        q0, q1: (n,) start and goal.
        vmax, amax: (n,) or scalar limits [rad/s], [rad/s²].
        sync: :class:`Sync` (``"time"`` or ``"phase"``).

    Returns:
        A :class:`TimedTrajectory` (piecewise quadratic).

    Raises:
        InvalidInputError: wrong shapes, NaN, or limits that are not > 0.
    """
    a0 = as_float_array(q0, "q0", (None,))
    a1 = as_float_array(q1, "q1", (len(a0),))
    v, a = check_limits(vmax, amax, len(a0))
    mode = _sync(sync)
    D = a1 - a0
    if mode is Sync.PHASE:
        moving = np.abs(D) > 0
        if not moving.any():
            return _still(a0)
        vs = np.min(v[moving] / np.abs(D[moving]))
        as_ = np.min(a[moving] / np.abs(D[moving]))
        T = float(profile_duration(np.array([1.0]), np.array([vs]), np.array([as_]))[0])
        peak = min(vs, np.sqrt(as_))  # triangle: peak velocity sqrt(a·1)
        ta = peak / as_
        return _assemble(a0, D / 1.0, np.array([ta]), np.array([as_]), T, shared=True)
    T = float(np.max(profile_duration(D, v, a)))
    if T == 0.0:
        return _still(a0)
    Dabs = np.abs(D)
    vj = np.minimum(v, 2.0 * Dabs / T)  # the least acceleration that still fits in T
    with np.errstate(divide="ignore", invalid="ignore"):
        aj = np.where(Dabs > 0, vj**2 / (vj * T - Dabs), 0.0)
        ta = np.where(Dabs > 0, vj / aj, 0.0)
    return _assemble(a0, np.sign(D), ta, aj, T, shared=False)


def point_to_point(waypoints: object, vmax: object, amax: object, *, sync: Sync | str = Sync.PHASE) -> TimedTrajectory:
    """Stop at every waypoint: one trapezoidal move per segment, back to back.

    With the default ``sync="phase"`` the motion is exactly the joint-space polyline through the
    waypoints.
    """
    W = check_waypoints(waypoints)
    n = W.shape[1]
    v, a = check_limits(vmax, amax, n)
    pieces = [trapezoidal(W[i], W[i + 1], v, a, sync=sync) for i in range(len(W) - 1)]
    if not pieces:
        return _still(W[0])
    return concatenate(pieces)


def concatenate(pieces: list[TimedTrajectory]) -> TimedTrajectory:
    """Trajectories one after the other (each must start where the previous ends)."""
    breaks, coeffs, offset = [np.zeros(1)], [], 0.0
    for p in pieces:
        if p.duration == 0.0:
            continue
        breaks.append(p.breaks[1:] + offset)
        coeffs.append(p.coefficients)
        offset += p.duration
    if not coeffs:
        return pieces[0]
    return TimedTrajectory(np.concatenate(breaks), np.concatenate(coeffs), pieces[0].joint_names)


def _sync(sync: Sync | str) -> Sync:
    try:
        return Sync(sync)
    except ValueError:
        raise InvalidInputError(f"sync must be one of {[s.value for s in Sync]}; got {sync!r}") from None


def _still(q: np.ndarray) -> TimedTrajectory:
    c = np.zeros((1, 4, len(q)))
    c[0, 0] = q
    return TimedTrajectory(np.array([0.0, 0.0]), c)


def _assemble(q0: np.ndarray, direction: np.ndarray, ta: np.ndarray, acc: np.ndarray, T: float, *, shared: bool) -> TimedTrajectory:
    """Piecewise-quadratic trajectory from per-joint (or one shared) accelerate/cruise/brake phases.

    ``direction`` scales the profile: sign(D) per joint, or D itself for a shared unit profile.
    """
    ta = np.broadcast_to(ta, q0.shape) if shared else ta
    acc = np.broadcast_to(acc, q0.shape) if shared else acc
    cuts = np.unique(np.concatenate([[0.0, T], ta, T - ta]))
    cuts = cuts[(cuts >= 0.0) & (cuts <= T)]
    mids = (cuts[:-1] + cuts[1:]) / 2
    # Acceleration of every joint on every piece: +a while t < ta, −a after T − ta, 0 between.
    phase_acc = np.where(mids[:, None] < ta, acc, np.where(mids[:, None] > T - ta, -acc, 0.0)) * direction
    coeffs = np.zeros((len(mids), 4, len(q0)))
    pos, vel = q0.astype(float).copy(), np.zeros_like(q0, dtype=float)
    for k, h in enumerate(np.diff(cuts)):
        coeffs[k, 0], coeffs[k, 1], coeffs[k, 2] = pos, vel, phase_acc[k] / 2
        pos = pos + vel * h + phase_acc[k] * h * h / 2
        vel = vel + phase_acc[k] * h
    return TimedTrajectory(cuts, coeffs)

"""Jerk-limited timing: Ruckig point to point, a C² cubic spline at rest (v = a = 0) through waypoints.

A trajectory whose jerk is piecewise constant is piecewise cubic in time, so every result here is an
ordinary :class:`~armopt.timing.TimedTrajectory`; its jerk is ``6 c₃`` on each piece
(:meth:`~armopt.timing.TimedTrajectory.sample_jerk`), and its peaks of velocity, acceleration and jerk
are exact, not sampled.

* Two waypoints: Ruckig's time-optimal jerk-limited profile, all joints time-synchronized (they
  start and finish together). Ruckig (MIT, github.com/pantor/ruckig) is the reference for exactly this
  problem, so armopt calls it rather than re-deriving its case analysis.
* More waypoints: the cubic spline through every waypoint that starts and ends at rest with zero
  acceleration (two free "virtual" knots, inside the first and the last segment, take the two extra
  end conditions — Biagiotti & Melchiorri, *Trajectory Planning for Automatic Machines and Robots*,
  §4.4.4), its knot times shrunk to the limits (velocity, acceleration and jerk) as
  :func:`~armopt.timing.cubic_spline` does. It passes every interior waypoint without stopping.
* A corner — the path turning by more than ``corner_angle`` at a waypoint — splits the path: the
  motion stops there (v = a = 0), so the spline does not swing wide around it, and each part is timed
  on its own.

``stop_at_waypoints=True`` instead follows the waypoint polyline exactly: a phase-synchronized
(straight-line) Ruckig profile per segment, at rest at every waypoint — the planner's fallback when
the spline leaves the joint limits or the validated corridor.
"""

from __future__ import annotations

import math

import numpy as np

from armopt._validate import as_positive_vector
from armopt.errors import ArmoptError, InvalidInputError
from armopt.kernels.timing import jerk_parts
from armopt.timing.spline import LIMIT_SLACK, held_limits, position_limit_arrays
from armopt.timing.trajectory import TimedTrajectory, check_limits, check_waypoints
from armopt.timing.trapezoid import concatenate

#: Jerk limit when the robot gives none (URDF has no jerk): ``DEFAULT_JERK_SCALE × amax`` [1/s], i.e.
#: a joint ramps its acceleration from 0 to its limit in 0.1 s. That keeps the acceleration's
#: spectrum mostly below ~10 Hz, under the first structural modes of arms of this size, and is the
#: order of the ratio of published limits (Franka: jerk 7500 rad/s³ over 15 rad/s² is 500 1/s, a
#: hard ceiling; industrial controllers ramp in 50–200 ms). Pass ``jmax`` to override.
DEFAULT_JERK_SCALE = 10.0  # [1/s]
#: A waypoint where the path turns by more than this is a corner and the motion stops there [rad]:
#: a turn past a right angle reverses the motion, and a spline through it overshoots the corner by
#: about its own braking distance.
DEFAULT_CORNER_ANGLE = math.pi / 2
#: Knot-time adjustment rounds and pieces per segment (as :func:`armopt.timing.cubic_spline`).
DEFAULT_ITERATIONS = 20
DEFAULT_SUBDIVISIONS = 3
_DAMPING = 0.6


class TimingError(ArmoptError):
    """A timing engine (Ruckig, TOPP-RA) found no trajectory for valid input."""


def default_jerk_limits(amax: object, n: int | None = None) -> np.ndarray:
    """``DEFAULT_JERK_SCALE × amax`` [rad/s³] (see :data:`DEFAULT_JERK_SCALE`)."""
    a = np.asarray(amax, dtype=float)
    return as_positive_vector(DEFAULT_JERK_SCALE * a, "amax", n if n is not None else max(a.size, 1))


def jerk_limited(
    waypoints: object,
    vmax: object,
    amax: object,
    jmax: object | None = None,
    *,
    corner_angle: float = DEFAULT_CORNER_ANGLE,
    stop_at_waypoints: bool = False,
    iterations: int = DEFAULT_ITERATIONS,
    subdivisions: int = DEFAULT_SUBDIVISIONS,
    position_limits: tuple[object, object] | None = None,
) -> TimedTrajectory:
    """A jerk-limited trajectory through the waypoints, at rest at both ends.

    With ``position_limits``, a part between two stops whose spline passes beyond them also stops
    at its waypoint nearest the limit it passes (the whole motion, v = a = 0), and is timed again,
    until no part leaves the limits (a part of one segment is a straight S-curve: within them).

    Args:
        waypoints: (T, n) joint positions.
        vmax, amax: (n,) or scalar limits [rad/s], [rad/s²].
        jmax: (n,) or scalar jerk limits [rad/s³]; ``None``: :func:`default_jerk_limits`.
        corner_angle: turn at a waypoint [rad], in joint space scaled by 1/vmax, above which the
            motion stops there (π: never, except where the path reverses exactly).
        stop_at_waypoints: stop at every waypoint, on the straight segments between them.
        iterations, subdivisions: knot-time rounds and pieces per segment of the spline.
        position_limits: ``(lower, upper)``, each (n,) or scalar [rad or m], or None.

    Returns:
        A :class:`TimedTrajectory` with |q̇| ≤ vmax, |q̈| ≤ amax, |jerk| ≤ jmax everywhere and
        q̇ = q̈ = 0 at both ends (and at corners).

    Raises:
        InvalidInputError: wrong shapes, NaN, limits that are not > 0, bad options.
        TimingError: Ruckig rejected a segment.
    """
    W = check_waypoints(waypoints)
    n = W.shape[1]
    v, a = check_limits(vmax, amax, n)
    j = default_jerk_limits(a, n) if jmax is None else as_positive_vector(jmax, "jmax", n)
    for name, value, low in (("iterations", iterations, 0), ("subdivisions", subdivisions, 2)):
        if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
            raise InvalidInputError(f"{name} must be an integer >= {low}; got {value!r}")
    angle = float(corner_angle)
    if not 0.0 <= angle <= math.pi:
        raise InvalidInputError(f"corner_angle must be in [0, π] rad; got {corner_angle!r}")
    bounds = None if position_limits is None else position_limit_arrays(position_limits, n)
    keep = np.concatenate([[True], np.any(np.diff(W, axis=0) != 0, axis=1)])
    W = np.ascontiguousarray(W[keep])
    if len(W) == 1:
        c = np.zeros((1, 4, n))
        c[0, 0] = W[0]
        return TimedTrajectory(np.array([0.0, 0.0]), c)
    if len(W) == 2 and not stop_at_waypoints:
        return _ruckig(W[0], W[1], v, a, j)  # point to point: time-synchronized, time-optimal
    cuts = np.arange(len(W)) if stop_at_waypoints else np.concatenate([[0], corners(W, v, angle), [len(W) - 1]])

    def part(cut: np.ndarray) -> TimedTrajectory:
        # Between two stops: the straight segment (one S-curve); otherwise the rest spline.
        h, c = jerk_parts(W, cut.astype(np.int64), v, a, j, int(iterations), int(subdivisions), _DAMPING)
        return TimedTrajectory(np.concatenate([[0.0], np.cumsum(h)]), c)

    if bounds is None:
        return part(cuts)
    lower, upper = held_limits(bounds, W)
    runs = [(int(i0), int(i1), part(np.array([i0, i1]))) for i0, i1 in zip(cuts[:-1], cuts[1:])]
    while True:  # rounds: every part that passes a limit is split at once (parts only shrink)
        out, split = [], False
        for i0, i1, traj in runs:
            stops = _limit_stops(W, i0, i1, traj, lower, upper) if i1 - i0 >= 2 else []
            if not stops:
                out.append((i0, i1, traj))
                continue
            split = True
            edges = [i0, *stops, i1]
            out += [(e0, e1, part(np.array([e0, e1]))) for e0, e1 in zip(edges[:-1], edges[1:])]
        runs = out
        if not split:
            return concatenate([traj for _, _, traj in runs])


def _limit_stops(W: np.ndarray, i0: int, i1: int, traj: TimedTrajectory, lower: np.ndarray, upper: np.ndarray) -> list[int]:
    """The interior waypoints of the part W[i0..i1] (timed as ``traj``) to stop at: for each joint
    that passes a limit, its waypoints that are local extremes within that overshoot of the limit
    (if none is, the one nearest the limit)."""
    lo, hi = traj.position_bounds()
    inner = np.arange(i0 + 1, i1)
    stops: set[int] = set()
    for sign, over in ((1.0, hi - upper), (-1.0, lower - lo)):
        for k in np.nonzero(over > LIMIT_SLACK)[0]:
            w = sign * W[:, k]
            limit = upper[k] if sign > 0 else -lower[k]
            near = inner[(w[inner] >= w[inner - 1]) & (w[inner] >= w[inner + 1]) & (w[inner] >= limit - over[k])]
            stops.update(near.tolist() if len(near) else [int(inner[np.argmax(w[inner])])])
    return sorted(stops)


def corners(W: np.ndarray, vmax: np.ndarray, corner_angle: float) -> np.ndarray:
    """Indices of the interior waypoints where the path (scaled by 1/vmax) turns by more than ``corner_angle``."""
    d = np.diff(W, axis=0) / vmax
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", d[:-1], d[1:])
    return np.nonzero(cos < math.cos(corner_angle) - 1e-12)[0] + 1


def point_to_point_jerk(q0: object, q1: object, vmax: object, amax: object, jmax: object | None = None) -> TimedTrajectory:
    """Ruckig's time-optimal rest-to-rest move q0 → q1, every joint time-synchronized.

    Args:
        q0, q1: (n,) start and goal.
        vmax, amax, jmax: (n,) or scalar limits [rad/s], [rad/s²], [rad/s³] (jmax None: default).

    Raises:
        InvalidInputError: wrong shapes, NaN, limits not > 0.
        TimingError: Ruckig found no trajectory.
    """
    a0 = check_waypoints(q0)[0]
    a1 = check_waypoints(q1)[0]
    if a1.shape != a0.shape:
        raise InvalidInputError(f"q0 and q1 must have the same length; got {a0.shape} and {a1.shape}")
    n = len(a0)
    v, a = check_limits(vmax, amax, n)
    j = default_jerk_limits(a, n) if jmax is None else as_positive_vector(jmax, "jmax", n)
    return _ruckig(a0, a1, v, a, j)


def _ruckig(q0: np.ndarray, q1: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray) -> TimedTrajectory:
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    n = len(q0)
    if not np.any(q1 != q0):
        c = np.zeros((1, 4, n))
        c[0, 0] = q0
        return TimedTrajectory(np.array([0.0, 0.0]), c)
    inp = InputParameter(n)
    inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
    margin = 1.0 - 1e-12  # Ruckig's profiles meet the limits exactly; rounding must not cross them
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (v * margin).tolist(), (a * margin).tolist(), (j * margin).tolist()
    traj = Trajectory(n)
    try:
        result = Ruckig(n).calculate(inp, traj)
    except ValueError as exc:  # a result code the bindings have no name for, e.g. -101 (duration out of range)
        raise TimingError(
            f"Ruckig found no jerk-limited trajectory from {q0.tolist()} to {q1.tolist()} ({exc}): the limits are too small "
            "for the distance (the duration leaves Ruckig's numerical range)"
        ) from None
    if result not in (Result.Working, Result.Finished):
        raise TimingError(f"Ruckig found no jerk-limited trajectory from {q0.tolist()} to {q1.tolist()}: {result}")
    T = traj.duration
    times = [np.cumsum(p.t) for p in traj.profiles[0]]
    breaks = np.unique(np.concatenate([[0.0, T], *times]))
    breaks = breaks[breaks <= T]
    breaks = breaks[np.concatenate([[True], np.diff(breaks) > 1e-12 * max(T, 1.0)])]
    breaks[-1] = T
    states = [traj.at_time(float(t)) for t in breaks]
    p = np.array([s[0] for s in states])
    vel = np.array([s[1] for s in states])
    acc = np.array([s[2] for s in states])
    p[-1], vel[-1], acc[-1] = q1, 0.0, 0.0
    h = np.diff(breaks)[:, None]
    c = np.empty((len(h), 4, n))
    c[:, 0], c[:, 1], c[:, 2] = p[:-1], vel[:-1], acc[:-1] / 2
    c[:, 3] = (acc[1:] - acc[:-1]) / (6 * h)
    return TimedTrajectory(breaks, c)


# ----------------------------------------------------------------------------- compiled kernels

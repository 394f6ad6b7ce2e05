"""C² cubic spline through waypoints, timed to the velocity and acceleration limits."""

from __future__ import annotations

import numpy as np

from armopt import kernels
from armopt.errors import InvalidInputError
from armopt.timing.trajectory import TimedTrajectory, check_limits, check_waypoints

#: Knot-time adjustment rounds at most, per fit; each costs one tridiagonal solve for all joints.
#: The adjustment stops earlier once four rounds bring no shorter duration.
DEFAULT_ITERATIONS = 20
#: Pieces per segment between two waypoints. With one cubic per segment the spline cannot follow
#: the time-optimal profile along its own path (bang-bang within a segment): even optimal knot
#: times (an NLP over them) stay 17 % above toppra's duration on random-walk paths. Three pieces
#: per segment, the extra knots' positions taken from the one-piece spline, give medians
#: (benchmarks/timing.py, ratio to toppra on the same curve): random walks 1.20 → 1.03, planner
#: outputs 1.065 → 1.017, smooth paths 1.012 → 1.007, in 0.14–0.55 ms for up to 7×50.
#: (More pieces gain little here and cost time: 4 → walks 1.022, 0.70 ms.)
DEFAULT_SUBDIVISIONS = 3
_DAMPING = 0.6


def cubic_spline(
    waypoints: object,
    vmax: object,
    amax: object,
    *,
    iterations: int = DEFAULT_ITERATIONS,
    subdivisions: int = DEFAULT_SUBDIVISIONS,
    position_limits: tuple[object, object] | None = None,
) -> TimedTrajectory:
    """The C² cubic spline through every waypoint, at rest at both ends, within the limits everywhere.

    Knot times start at each segment's velocity-limited time; then the intervals whose pieces have
    slack are shrunk by how far below the limits they run (max over joints of |q̇|/vmax and
    √(|q̈|/amax)), so every part of the path runs near a limit (:func:`armopt.kernels.spline_fit`).
    A final uniform time scaling makes the exact peaks (not samples) meet the limits, so the result
    is feasible by construction.

    With ``subdivisions`` s > 1 that spline is then cut into s pieces per segment (its own points
    at the cut times become knots: the same curve, with more knots to time) and the knot times are
    adjusted again, starting from the one-piece spline's timing. The waypoints are the
    knots ``s`` apart: ``trajectory.sample(trajectory.breaks[::s])[0]`` equals them.

    With ``position_limits``, a joint whose spline would pass beyond them between two waypoints is
    stopped at the waypoint nearer that limit (its velocity there pinned to 0: C¹ at that knot, for
    that joint alone; in the subdivided refit, once both waypoints of a segment are stopped, at a
    knot between them) and the spline fitted again, until no piece leaves the limits. A cubic at
    rest at both of its knots is monotone, so this ends within the limits whenever the knots are
    within them. (A waypoint on a joint limit, as the optimizer's bounds leave many, is otherwise
    overshot by nearly every spline through it.) A joint whose waypoints themselves pass a limit is
    held to its own extreme waypoint on that side instead (:func:`held_limits`).

    Consecutive repeated waypoints are merged (a zero-length segment carries no motion).

    Args:
        waypoints: (T, n) joint positions.
        vmax, amax: (n,) or scalar limits [rad/s], [rad/s²].
        iterations: knot-adjustment rounds per fit (0: uniform scaling only).
        subdivisions: pieces per segment (≥ 1).
        position_limits: ``(lower, upper)``, each (n,) or scalar [rad or m], or None.

    Raises:
        InvalidInputError: wrong shapes, NaN, limits that are not > 0, bad iterations/subdivisions,
            or position limits whose lower exceeds their upper.
    """
    W = check_waypoints(waypoints)
    v, a = check_limits(vmax, amax, W.shape[1])
    for name, value, low in (("iterations", iterations, 0), ("subdivisions", subdivisions, 1)):
        if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
            raise InvalidInputError(f"{name} must be an integer >= {low}; got {value!r}")
    bounds = None if position_limits is None else position_limit_arrays(position_limits, W.shape[1])
    keep = np.concatenate([[True], np.any(np.diff(W, axis=0) != 0, axis=1)])
    W = np.ascontiguousarray(W[keep])
    n = W.shape[1]
    if len(W) == 1:
        c = np.zeros((1, 4, n))
        c[0, 0] = W[0]
        return TimedTrajectory(np.array([0.0, 0.0]), c)
    dW = np.diff(W, axis=0)
    # Start: each segment at its slowest joint's cruise time, with room to accelerate.
    h0 = np.max(np.abs(dW) / v, axis=1) + np.max(np.sqrt(np.abs(dW) / a), axis=1)
    if bounds is not None:
        bounds = held_limits(bounds, W)
    pinned = np.zeros(W.shape, dtype=bool)
    h, c = _fit(W, pinned, v, a, h0, int(iterations), bounds)
    if subdivisions > 1:
        s = int(subdivisions)
        tau = (np.arange(1, s) / s)[None, :, None] * h[:, None, None]  # (K, s − 1, 1)
        inner = c[:, None, 0] + tau * (c[:, None, 1] + tau * (c[:, None, 2] + tau * c[:, None, 3]))
        W2 = np.vstack([np.concatenate([W[:-1, None], inner], axis=1).reshape(-1, n), W[-1:]])
        pinned2 = np.zeros(W2.shape, dtype=bool)
        pinned2[::s] = pinned
        # The one-piece spline's own timing: the fit can only shorten it.
        h, c = _fit(W2, pinned2, v, a, np.repeat(h / s, s), int(iterations), bounds, stride=s)
    return TimedTrajectory(np.concatenate([[0.0], np.cumsum(h)]), c)


def _fit(W, pinned, v, a, h0, iterations, bounds, stride=1):
    """:func:`armopt.kernels.spline_fit` from the intervals h0, ``pinned`` (updated in place) grown
    by the knots where a piece leaves ``bounds`` (lower, upper) until none does. Each round pins
    every offending piece's knot at once, and only knots not pinned before, so it ends; a few
    rounds in practice (a 10,000 × 7 random walk with 40 % of its values on a limit: 7 fits, 1 s).
    With ``stride`` s > 1 (the subdivided fit: the waypoints are every s-th knot) the knot pinned
    is the waypoint of the piece's segment nearer the limit, or the other, before its own ends.
    Returns (h, c)."""
    jmax = np.full(len(v), np.inf)
    c = np.empty((len(h0), 4, W.shape[1]))
    while True:
        h = h0.copy()
        kernels.spline_fit(W, False, pinned, v, a, jmax, h, iterations, _DAMPING, c)
        if bounds is None:
            return h, c
        lo, hi = TimedTrajectory(np.concatenate([[0.0], np.cumsum(h)]), c).piece_position_bounds()
        above, below = hi > bounds[1] + LIMIT_SLACK, lo < bounds[0] - LIMIT_SLACK
        grown = False
        for (k, j), upper in [(kj, True) for kj in zip(*np.nonzero(above))] + [(kj, False) for kj in zip(*np.nonzero(below))]:
            g0 = (k // stride) * stride  # the waypoints around piece k, then its own ends
            for a0, a1 in [(g0, g0 + stride), (k, k + 1)] if stride > 1 else [(k, k + 1)]:
                near, far = (a0, a1) if (W[a0, j] >= W[a1, j]) == upper else (a1, a0)
                free = [i for i in (near, far) if 0 < i < len(W) - 1 and not pinned[i, j]]
                if free:  # the knot nearer the limit; if it is stopped already, the other
                    pinned[free[0], j] = grown = True
                    break
        if not grown:
            return h, c  # every offending piece is at rest at both ends


def held_limits(bounds: tuple[np.ndarray, np.ndarray], W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``bounds`` widened on each side that a joint's own waypoints W pass, to their extreme there:
    no timing through W can keep within the limit itself, but stopping at the extreme waypoint keeps
    the motion from going further (a goal within the planner's 1e-5 rad limit tolerance beyond a
    limit, as MotionBenchMaker's Fetch rolls at ±π, or a continuous joint's unwrapped angle)."""
    lower, upper = bounds
    return np.minimum(lower, W.min(axis=0)), np.maximum(upper, W.max(axis=0))


#: Overshoot beyond the position limits that is not corrected [rad or m] (rounding).
LIMIT_SLACK = 1e-12


def position_limit_arrays(limits, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` as two (n,) arrays, checked."""
    if not isinstance(limits, tuple | list | np.ndarray) or len(limits) != 2:
        raise InvalidInputError(f"position_limits must be (lower, upper); got {type(limits).__name__}")
    try:
        lower, upper = (np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in limits)
    except (TypeError, ValueError):
        raise InvalidInputError(f"position_limits must be two arrays of shape ({n},) or scalars") from None
    if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(lower > upper):
        raise InvalidInputError("position_limits: each lower limit must be a number <= its upper limit")
    return lower, upper

"""C² cubic spline through waypoints, timed to the velocity and acceleration limits."""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgtsv

from armopt.timing.trajectory import TimedTrajectory, check_limits, check_waypoints

#: Knot-time adjustment rounds at most; each costs one tridiagonal solve for all joints. The
#: adjustment stops earlier once three rounds bring no shorter duration. Measured on random 7×50
#: paths (smooth and random-walk): 8 rounds with damping 0.6 come within 1 % of 200 rounds, and
#: are 2–4 % shorter than the neighbour-smoothed update used before (``benchmarks/timing.py``).
DEFAULT_ITERATIONS = 8
_DAMPING = 0.6


def cubic_spline(waypoints: object, vmax: object, amax: object, *, iterations: int = DEFAULT_ITERATIONS) -> TimedTrajectory:
    """The C² cubic spline through every waypoint, at rest at both ends, within the limits everywhere.

    Knot times start at each segment's velocity-limited time; then each interval is stretched or
    shrunk by how hard its own piece pushes its limits (max over joints of |q̇|/vmax and
    √(|q̈|/amax)), so every part of the path runs near a limit. A final uniform time scaling makes the
    exact peaks (not samples) meet the limits, so the result is feasible by construction.

    Consecutive repeated waypoints are merged (a zero-length segment carries no motion).

    Args:
        waypoints: (T, n) joint positions.
        vmax, amax: (n,) or scalar limits [rad/s], [rad/s²].
        iterations: knot-adjustment rounds (0: uniform scaling only).

    Raises:
        InvalidInputError: wrong shapes, NaN, or limits that are not > 0.
    """
    W = check_waypoints(waypoints)
    v, a = check_limits(vmax, amax, W.shape[1])
    keep = np.concatenate([[True], np.any(np.diff(W, axis=0) != 0, axis=1)])
    W = W[keep]
    if len(W) == 1:
        c = np.zeros((1, 4, W.shape[1]))
        c[0, 0] = W[0]
        return TimedTrajectory(np.array([0.0, 0.0]), c)
    dW = np.diff(W, axis=0)
    # Start: each segment at its slowest joint's cruise time, with room to accelerate.
    h = np.max(np.abs(dW) / v, axis=1) + np.max(np.sqrt(np.abs(dW) / a), axis=1)
    best, stale = None, 0
    for it in range(iterations + 1):
        coeffs = _clamped_coefficients(W, h)
        ratio = _piece_ratios(coeffs, h, v, a)  # (K,) ≥ 1 means that piece is too fast
        scale = float(ratio.max())
        duration = scale * h.sum()
        if best is None or duration < best[0] * (1 - 1e-4):
            best, stale = (duration, h * scale), 0
        else:
            stale += 1
        if it == iterations or stale >= 3:
            break
        # Stretch the intervals that push their limits, shrink the ones with slack (a damped
        # correction: the spline is global, so each interval also moves its neighbours' peaks).
        h = h * scale * (ratio / scale) ** _DAMPING
    h = best[1]
    coeffs = _clamped_coefficients(W, h)
    # Exact feasibility after rounding: scale once more by the (≈1) remaining ratio.
    final = float(_piece_ratios(coeffs, h, v, a).max())
    if final > 1.0 - 1e-12:  # a margin over rounding, so sampled peaks never exceed a limit
        h = h * final * (1 + 1e-11)
        coeffs = _clamped_coefficients(W, h)
    return TimedTrajectory(np.concatenate([[0.0], np.cumsum(h)]), coeffs)


def _clamped_coefficients(W: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Cubic pieces (K, 4, n) through W with knot intervals h and zero end velocities.

    Solves the tridiagonal system for the knot velocities m (m₀ = m_K = 0):
    hᵢ mᵢ₋₁ + 2(hᵢ₋₁ + hᵢ) mᵢ + hᵢ₋₁ mᵢ₊₁ = 3 (hᵢ Δᵢ₋₁ + hᵢ₋₁ Δᵢ), Δ = slope of each chord.
    """
    K, n = len(h), W.shape[1]
    slope = np.diff(W, axis=0) / h[:, None]
    m = np.zeros((K + 1, n))
    if K > 1:
        hl, hr = h[:-1], h[1:]
        rhs = 3 * (hr[:, None] * slope[:-1] + hl[:, None] * slope[1:])
        # Row i: sub-diagonal h_i (m_{i-1}), diagonal 2(h_{i-1} + h_i), super-diagonal h_{i-1} (m_{i+1}).
        diag = 2 * (hl + hr)
        if K == 2:  # one unknown knot velocity (LAPACK wants non-empty off-diagonals)
            m[1] = rhs[0] / diag[0]
        else:
            _, _, _, sol, info = dgtsv(hr[1:], diag, hl[:-1], rhs)
            if info != 0:  # only possible for non-positive intervals, which the caller never passes
                raise ArithmeticError(f"spline system is singular (LAPACK dgtsv info={info})")
            m[1:-1] = sol
    hh = h[:, None]
    c = np.empty((K, 4, n))
    c[:, 0] = W[:-1]
    c[:, 1] = m[:-1]
    c[:, 2] = (3 * slope - 2 * m[:-1] - m[1:]) / hh
    c[:, 3] = (m[:-1] + m[1:] - 2 * slope) / hh**2
    return c


def _piece_ratios(c: np.ndarray, h: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> np.ndarray:
    """Per piece: max over joints of max(|q̇|/vmax, √(|q̈|/amax)), from exact extrema."""
    hh = h[:, None]
    c1, c2, c3 = c[:, 1], c[:, 2], c[:, 3]
    a_end = 2 * c2 + 6 * c3 * hh
    vpk = np.maximum(np.abs(c1), np.abs(c1 + (c2 + 0.5 * a_end) * hh))  # q̇(h) = c1 + 2c2h + 3c3h²
    # Interior velocity extremum at τ = −c2 / (3c3) where q̈ changes sign: q̇(τ) = c1 − c2² / (3c3).
    den = np.where(c3 != 0.0, 3.0 * c3, np.inf)
    tau = -c2 / den
    inside = (tau > 0) & (tau < hh)
    vpk = np.where(inside, np.maximum(vpk, np.abs(c1 - c2 * c2 / den)), vpk)
    apk = np.maximum(np.abs(2 * c2), np.abs(a_end))
    return np.maximum((vpk / vmax).max(axis=1), np.sqrt((apk / amax).max(axis=1)))

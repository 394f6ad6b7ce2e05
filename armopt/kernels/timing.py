"""The spline timing's compiled fit (:mod:`armopt.timing.spline`): cubic pieces through waypoints
at rest at both ends, their exact peak ratios, and the knot-interval adjustment (tested against scipy)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from armopt.kernels._jit import JIT


@njit(**JIT)
def spline_coefficients(W, h, c):
    """Cubic pieces c (K, 4, n) through W (K + 1, n) with knot intervals h (K,), at rest at both
    ends: the knot velocities m solve hᵢ mᵢ₋₁ + 2(hᵢ₋₁ + hᵢ) mᵢ + hᵢ₋₁ mᵢ₊₁ = 3 (hᵢ Δᵢ₋₁ + hᵢ₋₁ Δᵢ)
    (Δ: chord slopes; m₀ = m_K = 0), a diagonally dominant tridiagonal system (Thomas algorithm)."""
    K, n = h.shape[0], W.shape[1]
    slope = np.empty((K, n))
    for k in range(K):
        for j in range(n):
            slope[k, j] = (W[k + 1, j] - W[k, j]) / h[k]
    m = np.zeros((K + 1, n))
    if K > 1:
        cp = np.empty(K - 1)
        dp = np.empty((K - 1, n))
        for r in range(K - 1):  # row r: knot i = r + 1
            hl, hr = h[r], h[r + 1]
            denom = 2.0 * (hl + hr) - (hr * cp[r - 1] if r > 0 else 0.0)
            cp[r] = hl / denom
            for j in range(n):
                rhs = 3.0 * (hr * slope[r, j] + hl * slope[r + 1, j])
                if r > 0:
                    rhs -= hr * dp[r - 1, j]
                dp[r, j] = rhs / denom
        for j in range(n):
            m[K - 1, j] = dp[K - 2, j]
        for r in range(K - 3, -1, -1):
            for j in range(n):
                m[r + 1, j] = dp[r, j] - cp[r] * m[r + 2, j]
    for k in range(K):
        hk = h[k]
        for j in range(n):
            c[k, 0, j] = W[k, j]
            c[k, 1, j] = m[k, j]
            c[k, 2, j] = (3.0 * slope[k, j] - 2.0 * m[k, j] - m[k + 1, j]) / hk
            c[k, 3, j] = (m[k, j] + m[k + 1, j] - 2.0 * slope[k, j]) / (hk * hk)


@njit(**JIT)
def piece_ratios(c, h, vmax, amax, out):
    """Per piece k: max over joints of max(|q̇|/vmax, √(|q̈|/amax)), from the exact extrema
    (q̇ peaks at the ends or where q̈ changes sign; q̈ is linear)."""
    K, n = c.shape[0], c.shape[2]
    for k in range(K):
        hk = h[k]
        best = 0.0
        for j in range(n):
            c1, c2, c3 = c[k, 1, j], c[k, 2, j], c[k, 3, j]
            a_end = 2.0 * c2 + 6.0 * c3 * hk
            vpk = max(abs(c1), abs(c1 + (c2 + 0.5 * a_end) * hk))
            if c3 != 0.0:
                tau = -c2 / (3.0 * c3)
                if 0.0 < tau < hk:
                    vpk = max(vpk, abs(c1 - c2 * c2 / (3.0 * c3)))
            apk = max(abs(2.0 * c2), abs(a_end))
            best = max(best, vpk / vmax[j], math.sqrt(apk / amax[j]))
        out[k] = best


@njit(**JIT)
def spline_fit(W, vmax, amax, h, iterations, damping, c):
    """Knot intervals h (K,) for the spline through W, in place, and its pieces c.

    Each round steps from the best timing so far: intervals whose piece has slack shrink by
    (its ratio)^damping (the pieces at a limit keep theirs), then the whole spline is scaled to
    its limits. A round that brings no shorter duration halves the damping (the spline is global:
    shrinking one interval raises its neighbours' peaks). Feasible by construction: the result's
    exact peaks meet the limits, with a 1e-11 margin over rounding.
    """
    K = h.shape[0]
    ratio = np.empty(K)
    best_h = h.copy()
    best_ratio = np.ones(K)
    best, stale = np.inf, 0
    for it in range(iterations + 1):
        spline_coefficients(W, h, c)
        piece_ratios(c, h, vmax, amax, ratio)
        scale = ratio.max()
        duration = scale * h.sum()
        if duration < best * (1.0 - 1e-4):
            best, stale = duration, 0
            for k in range(K):
                best_h[k] = h[k] * scale
                best_ratio[k] = ratio[k] / scale
        else:
            stale += 1
            damping *= 0.5
        if it == iterations or stale >= 4:
            break
        for k in range(K):
            h[k] = best_h[k] * best_ratio[k] ** damping
    h[:] = best_h
    spline_coefficients(W, h, c)
    piece_ratios(c, h, vmax, amax, ratio)
    final = ratio.max()
    if final > 1.0 - 1e-12:
        for k in range(K):
            h[k] *= final * (1.0 + 1e-11)
        spline_coefficients(W, h, c)

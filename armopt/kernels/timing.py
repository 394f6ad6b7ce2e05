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
def piece_ratios(c, h, vmax, amax, jmax, out):
    """Per piece k: max over joints of max(|q̇|/vmax, √(|q̈|/amax), ∛(|jerk|/jmax)), from the exact
    extrema (q̇ peaks at the ends or where q̈ changes sign; q̈ is linear; jerk is constant). An
    infinite jmax leaves jerk out."""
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
            best = max(best, vpk / vmax[j], math.sqrt(apk / amax[j]), math.pow(6.0 * abs(c3) / jmax[j], 1.0 / 3.0))
        out[k] = best


@njit(**JIT)
def spline_fit(W, rest, vmax, amax, jmax, h, iterations, damping, c):
    """Knot intervals h (K,) for the spline through W, in place, and its pieces c: the natural
    spline of :func:`spline_coefficients`, or with ``rest`` the rest spline of
    :func:`rest_spline_coefficients` (q̇ = q̈ = 0 at both ends); jerk is limited by jmax (inf: not).

    Each round steps from the best timing so far: intervals whose piece has slack shrink by
    (its ratio)^damping (the pieces at a limit keep theirs), then the whole spline is scaled to
    its limits. A round that brings no shorter duration halves the damping (the spline is global:
    shrinking one interval raises its neighbours' peaks). Feasible by construction: the result's
    exact peaks meet the limits, with a 1e-11 margin over rounding (a uniform time scaling λ
    divides velocity by λ, acceleration by λ², jerk by λ³ and leaves the curve unchanged).
    """
    K = h.shape[0]
    ratio = np.empty(K)
    best_h = h.copy()
    best_ratio = np.ones(K)
    best, stale = np.inf, 0
    for it in range(iterations + 1):
        _coefficients(W, rest, h, c)
        piece_ratios(c, h, vmax, amax, jmax, ratio)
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
    _coefficients(W, rest, h, c)
    piece_ratios(c, h, vmax, amax, jmax, ratio)
    final = ratio.max()
    if final > 1.0 - 1e-12:
        for k in range(K):
            h[k] *= final * (1.0 + 1e-11)
        _coefficients(W, rest, h, c)


@njit(**JIT)
def _coefficients(W, rest, h, c):
    if rest:
        rest_spline_coefficients(W, h, c)
    else:
        spline_coefficients(W, h, c)


@njit(**JIT)
def rest_spline_coefficients(Y, h, c):
    """Cubic pieces c (K, 4, n) through the knots Y (K + 1, n), K ≥ 3, with q̇ = q̈ = 0 at both ends.

    Unknowns: the knot accelerations M₁ … M_{K−1} (M₀ = M_K = 0). The knots Y[1] and Y[K−1] are
    free: q̇(0) = 0 puts Y[1] = Y[0] + h₀² M₁ / 6 (and likewise at the end), which keeps the usual C²
    system hᵢ₋₁ Mᵢ₋₁ + 2(hᵢ₋₁ + hᵢ) Mᵢ + hᵢ Mᵢ₊₁ = 6 (sᵢ − sᵢ₋₁) (s: chord slopes) tridiagonal.
    Its rows stay diagonally dominant after elimination (Thomas algorithm).
    """
    K, n = h.shape[0], Y.shape[1]
    m = K - 1
    sub, dia, sup = np.zeros(m), np.zeros(m), np.zeros(m)
    for r in range(m):
        i = r + 1
        sub[r] = h[i - 1] if r > 0 else 0.0
        dia[r] = 2.0 * (h[i - 1] + h[i])
        sup[r] = h[i] if r < m - 1 else 0.0
    alpha, beta = h[0] * h[0] / 6.0, h[K - 1] * h[K - 1] / 6.0
    # M₁'s share of s₀ (+α/h₀) and s₁ (−α/h₁), moved to the left-hand side of rows 1 and 2.
    dia[0] += 6.0 * alpha * (1.0 / h[1] + 1.0 / h[0])
    if m > 1:
        sub[1] -= 6.0 * alpha / h[1]
    # M_{K−1}'s share of s_{K−2} (+β/h_{K−2}) and s_{K−1} (−β/h_{K−1}), rows K − 1 and K − 2.
    dia[m - 1] += 6.0 * beta * (1.0 / h[K - 1] + 1.0 / h[K - 2])
    if m > 1:
        sup[m - 2] -= 6.0 * beta / h[K - 2]
    Yc = Y.copy()  # the free knots' fixed parts: Y[1] = Y[0] + α M₁, Y[K−1] = Y[K] + β M_{K−1}
    for jj in range(n):
        Yc[1, jj] = Y[0, jj]
        Yc[K - 1, jj] = Y[K, jj]
    slope = np.empty((K, n))
    for k in range(K):
        for jj in range(n):
            slope[k, jj] = (Yc[k + 1, jj] - Yc[k, jj]) / h[k]
    # Thomas algorithm, all joints at once.
    cp = np.empty(m)
    dp = np.empty((m, n))
    for r in range(m):
        denom = dia[r] - (sub[r] * cp[r - 1] if r > 0 else 0.0)
        cp[r] = sup[r] / denom
        for jj in range(n):
            rhs = 6.0 * (slope[r + 1, jj] - slope[r, jj])
            if r > 0:
                rhs -= sub[r] * dp[r - 1, jj]
            dp[r, jj] = rhs / denom
    M = np.zeros((K + 1, n))
    for jj in range(n):
        M[m, jj] = dp[m - 1, jj]
    for r in range(m - 2, -1, -1):
        for jj in range(n):
            M[r + 1, jj] = dp[r, jj] - cp[r] * M[r + 2, jj]
    y = Yc
    for jj in range(n):
        y[1, jj] = Y[0, jj] + alpha * M[1, jj]
        y[K - 1, jj] = Y[K, jj] + beta * M[K - 1, jj]
    for k in range(K):
        hk = h[k]
        for jj in range(n):
            s = (y[k + 1, jj] - y[k, jj]) / hk
            c[k, 0, jj] = y[k, jj]
            c[k, 1, jj] = s - hk * (2.0 * M[k, jj] + M[k + 1, jj]) / 6.0
            c[k, 2, jj] = 0.5 * M[k, jj]
            c[k, 3, jj] = (M[k + 1, jj] - M[k, jj]) / (6.0 * hk)

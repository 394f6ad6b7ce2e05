"""The timings' compiled parts: the spline fit of :mod:`armopt.timing.spline` (cubic pieces through
waypoints at rest at both ends, their exact peak ratios, the knot-interval adjustment; tested
against scipy) and the jerk-limited timing of :mod:`armopt.timing.jerk` (its closed-form S-curve,
straight segments and rest splines between corners), in this package so that its on-disk cache
is invalidated with the kernels they call (:mod:`armopt.kernels._jit`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from armopt.kernels._jit import JIT


@njit(**JIT)
def spline_coefficients(W, h, c, pinned):
    """Cubic pieces c (K, 4, n) through W (K + 1, n) with knot intervals h (K,), at rest at both
    ends: the knot velocities m solve hᵢ mᵢ₋₁ + 2(hᵢ₋₁ + hᵢ) mᵢ + hᵢ₋₁ mᵢ₊₁ = 3 (hᵢ Δᵢ₋₁ + hᵢ₋₁ Δᵢ)
    (Δ: chord slopes; m₀ = m_K = 0), a diagonally dominant tridiagonal system (Thomas algorithm).
    A knot ``pinned[i, j]`` has mᵢ = 0 for joint j instead of its row: the joint stops there (q̈ may
    jump at that knot, C¹; its two sides are clamped splines)."""
    K, n = h.shape[0], W.shape[1]
    slope = np.empty((K, n))
    for k in range(K):
        for j in range(n):
            slope[k, j] = (W[k + 1, j] - W[k, j]) / h[k]
    m = np.zeros((K + 1, n))
    if K > 1:
        cp = np.empty((K - 1, n))
        dp = np.empty((K - 1, n))
        for r in range(K - 1):  # row r: knot i = r + 1
            hl, hr = h[r], h[r + 1]
            for j in range(n):
                if pinned[r + 1, j]:  # the row mᵢ = 0: nothing carries over to the next row
                    cp[r, j] = 0.0
                    dp[r, j] = 0.0
                    continue
                denom = 2.0 * (hl + hr) - (hr * cp[r - 1, j] if r > 0 else 0.0)
                cp[r, j] = hl / denom
                rhs = 3.0 * (hr * slope[r, j] + hl * slope[r + 1, j])
                if r > 0:
                    rhs -= hr * dp[r - 1, j]
                dp[r, j] = rhs / denom
        for j in range(n):
            m[K - 1, j] = dp[K - 2, j]
        for r in range(K - 3, -1, -1):
            for j in range(n):
                m[r + 1, j] = dp[r, j] - cp[r, j] * m[r + 2, j]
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
def spline_fit(W, rest, pinned, vmax, amax, jmax, h, iterations, damping, c):
    """Knot intervals h (K,) for the spline through W, in place, and its pieces c: the spline of
    :func:`spline_coefficients` (stopped at the ``pinned`` (K + 1, n) knots), or with ``rest`` the
    rest spline of :func:`rest_spline_coefficients` (q̇ = q̈ = 0 at both ends; ``pinned`` unused);
    jerk is limited by jmax (inf: not).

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
        _coefficients(W, rest, pinned, h, c)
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
    _coefficients(W, rest, pinned, h, c)
    piece_ratios(c, h, vmax, amax, jmax, ratio)
    final = ratio.max()
    if final > 1.0 - 1e-12:
        for k in range(K):
            h[k] *= final * (1.0 + 1e-11)
        _coefficients(W, rest, pinned, h, c)


@njit(**JIT)
def _coefficients(W, rest, pinned, h, c):
    if rest:
        rest_spline_coefficients(W, h, c)
    else:
        spline_coefficients(W, h, c, pinned)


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


@njit(**JIT)
def s_curve(V, A, J):
    """The time-optimal rest-to-rest profile over a unit distance: phase durations (7,) [s] and jerks (7,).

    Jerk +J, 0, −J while accelerating, 0 while cruising, −J, 0, +J while braking (phases may be
    empty); the classic closed form (Biagiotti & Melchiorri §3.4): whether the acceleration limit
    and the velocity limit are reached.
    """
    if V * J >= A * A:
        tj, ta = A / J, V / A + A / J
    else:
        tj = math.sqrt(V / J)
        ta = 2.0 * tj
    if V * ta <= 1.0:
        tv = 1.0 / V - ta
    else:
        tv = 0.0
        tj = A / J
        ta = 0.5 * (tj + math.sqrt(tj * tj + 4.0 / A))
        if ta < 2.0 * tj:
            tj = (1.0 / (2.0 * J)) ** (1.0 / 3.0)
            ta = 2.0 * tj
    flat = max(ta - 2.0 * tj, 0.0)
    return np.array([tj, flat, tj, tv, tj, flat, tj]), np.array([J, 0.0, -J, 0.0, -J, 0.0, J])


@njit(**JIT)
def _straight(q0, q1, v, a, j, h, c, k):
    """The straight segment q0 → q1 at rest at both ends, written to h[k:], c[k:]: one time-optimal
    1-D profile s(t) ∈ [0, 1] (the tightest joint's limits over its share of the distance), every
    joint in phase. Returns the next free piece index."""
    n = q0.shape[0]
    V = A = J = np.inf
    for jj in range(n):
        d = abs(q1[jj] - q0[jj])
        if d > 0.0:
            V, A, J = min(V, v[jj] / d), min(A, a[jj] / d), min(J, j[jj] / d)
    margin = 1.0 - 1e-12  # rounding in the integration below stays inside the limits
    durations, jerks = s_curve(V * margin, A * margin, J * margin)
    pos = vel = acc = 0.0
    for p in range(7):
        dt, jk = durations[p], jerks[p]
        if dt <= 0.0:
            continue
        h[k] = dt
        for jj in range(n):
            D = q1[jj] - q0[jj]
            c[k, 0, jj] = q0[jj] + D * pos
            c[k, 1, jj] = D * vel
            c[k, 2, jj] = D * acc / 2.0
            c[k, 3, jj] = D * jk / 6.0
        pos, vel, acc = pos + dt * (vel + dt * (acc / 2.0 + dt * jk / 6.0)), vel + dt * (acc + dt * jk / 2.0), acc + dt * jk
        k += 1
    return k


@njit(**JIT)
def _rest_spline_part(W, v, a, j, iterations, subdivisions, damping, h_out, c_out, k):
    """The spline at rest through W (T ≥ 3 waypoints) timed to the limits, written to h_out[k:],
    c_out[k:] (as :func:`armopt.timing.cubic_spline`: a fit with one piece per segment — the first
    and last halved by a virtual knot — then one with ``subdivisions`` pieces per segment whose inner
    knots lie on the first fit's curve). Returns the next free piece index."""
    T, n = W.shape
    K1 = T + 1
    Y = np.empty((K1 + 1, n))
    h = np.empty(K1)
    for jj in range(n):
        Y[0, jj] = Y[1, jj] = W[0, jj]
        Y[K1, jj] = Y[K1 - 1, jj] = W[T - 1, jj]
    for i in range(1, T - 1):
        for jj in range(n):
            Y[i + 1, jj] = W[i, jj]
    for g in range(T - 1):
        hv = ha = hj = 0.0
        for jj in range(n):
            d = abs(W[g + 1, jj] - W[g, jj])
            hv, ha, hj = max(hv, d / v[jj]), max(ha, math.sqrt(d / a[jj])), max(hj, (d / j[jj]) ** (1.0 / 3.0))
        seg = hv + ha + hj
        if g == 0:
            h[0] = h[1] = seg / 2.0
        elif g == T - 2:
            h[K1 - 2] = h[K1 - 1] = seg / 2.0
        else:
            h[g + 1] = seg
    if T == 2:
        return k  # not reached: two waypoints are a straight segment
    c = np.empty((K1, 4, n))
    spline_fit(Y, True, np.zeros((1, 1), dtype=np.bool_), v, a, j, h, iterations, damping, c)
    s = subdivisions
    K2 = (T - 1) * s
    Y2 = np.empty((K2 + 1, n))
    h2 = np.empty(K2)
    t0, piece, piece_t0 = 0.0, 0, 0.0
    for g in range(T - 1):
        seg = h[0] + h[1] if g == 0 else (h[K1 - 2] + h[K1 - 1] if g == T - 2 else h[g + 1])
        for r in range(s):
            t = t0 + seg * r / s
            while piece < K1 - 1 and t >= piece_t0 + h[piece]:
                piece_t0 += h[piece]
                piece += 1
            tau = t - piece_t0
            for jj in range(n):
                Y2[g * s + r, jj] = c[piece, 0, jj] + tau * (c[piece, 1, jj] + tau * (c[piece, 2, jj] + tau * c[piece, 3, jj]))
            h2[g * s + r] = seg / s
        for jj in range(n):
            Y2[g * s, jj] = W[g, jj]  # the waypoints exactly
        t0 += seg
    for jj in range(n):
        Y2[K2, jj] = W[T - 1, jj]
    c2 = np.empty((K2, 4, n))
    spline_fit(Y2, True, np.zeros((1, 1), dtype=np.bool_), v, a, j, h2, iterations, damping, c2)
    for p in range(K2):
        h_out[k] = h2[p]
        for q in range(4):
            for jj in range(n):
                c_out[k, q, jj] = c2[p, q, jj]
        k += 1
    return k


@njit(**JIT)
def jerk_parts(W, cuts, v, a, j, iterations, subdivisions, damping):
    """Pieces (h, c) of the whole motion: between consecutive stops ``cuts`` a straight S-curve (one
    segment) or the rest spline (more)."""
    n = W.shape[1]
    cap = 7 * (W.shape[0] - 1) + subdivisions * (W.shape[0] - 1)
    h = np.empty(cap)
    c = np.empty((cap, 4, n))
    k = 0
    for i in range(cuts.shape[0] - 1):
        s, e = cuts[i], cuts[i + 1]
        if e - s == 1:
            k = _straight(W[s], W[e], v, a, j, h, c, k)
        else:
            k = _rest_spline_part(W[s : e + 1], v, a, j, iterations, subdivisions, damping, h, c, k)
    return h[:k].copy(), c[:k].copy()

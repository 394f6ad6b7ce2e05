"""The IK solvers' compiled inner loops: the pose residual and its Jacobian, LM / Gauss-Newton /
gradient descent from one seed, and LM over a batch of targets.

An IK iteration is a few hundred flops on 3×3 and 7×7 matrices; in Python each numpy call costs
more than its arithmetic (a single LM solve was ~0.3 ms, < 5 % of it arithmetic). Compiled, a whole
IK solve takes microseconds. The arithmetic is that of :mod:`armopt.ik.target` (tested equal).
``chain`` is a :class:`armopt.kernels.kinematics.ChainArrays`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from armopt.kernels._jit import JIT
from armopt.kernels.kinematics import frame_pose, joint_frames

#: Method codes of :func:`solve_seed` (the order of :class:`armopt.ik.Method`).
LM, GAUSS_NEWTON, GRADIENT = 0, 1, 2


@njit(**JIT)
def _log3(E, out):
    """Rotation vector of E (|ω| ≤ π), as :func:`armopt.transforms.so3_log`."""
    cos = min(max((E[0, 0] + E[1, 1] + E[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    v0, v1, v2 = E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]
    sin = 0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = math.atan2(sin, cos)
    if sin >= 1e-6:
        scale = theta / (2.0 * sin)
    elif cos >= 0.0:
        scale = 0.5 + theta * theta / 12.0
    else:  # θ ≈ π: E + Eᵀ = 2 cos I + 2 (1 − cos) aaᵀ; its row of the largest |aᵢ| is ∝ a
        i = 0
        for k in range(1, 3):
            if E[k, k] > E[i, i]:
                i = k
        a0, a1, a2 = E[i, 0] + E[0, i], E[i, 1] + E[1, i], E[i, 2] + E[2, i]
        if i == 0:
            a0 -= 2.0 * cos
        elif i == 1:
            a1 -= 2.0 * cos
        else:
            a2 -= 2.0 * cos
        nrm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if a0 * v0 + a1 * v1 + a2 * v2 < 0:
            nrm = -nrm
        out[0], out[1], out[2] = a0 / nrm * theta, a1 / nrm * theta, a2 / nrm * theta
        return
    out[0], out[1], out[2] = v0 * scale, v1 * scale, v2 * scale


@njit(**JIT)
def evaluate(q, chain, fj, Fp, RtT, pt, w, jacobian, R, p, r, J, ep, er):
    """Fill r (6,) = w ⊙ [R_tᵀ(p_f − p_t); log(R_tᵀ R_f)], ep, er (unweighted) and, if ``jacobian``,
    J (6, n) = w ⊙ [R_tᵀ J_v; J_l⁻¹(e) R_tᵀ J_ω] (J_v, J_ω: the world-aligned frame Jacobian)."""
    axis, revolute, anc = chain.axis, chain.revolute, chain.ancestors
    n = q.shape[0]
    Rf = np.empty((3, 3))
    pf = np.empty(3)
    joint_frames(q, chain, R, p)
    frame_pose(R, p, fj, Fp, Rf, pf)
    E = np.empty((3, 3))
    for a in range(3):
        acc = 0.0
        for b in range(3):
            acc += RtT[a, b] * (pf[b] - pt[b])
            s = 0.0
            for c in range(3):
                s += RtT[a, c] * Rf[c, b]
            E[a, b] = s
        ep[a] = acc
    _log3(E, er)
    for a in range(3):
        r[a] = ep[a] * w[a]
        r[3 + a] = er[a] * w[3 + a]
    if not jacobian:
        return
    # J_l⁻¹(e) = I − ½[e]× + coef [e]×²
    th = math.sqrt(er[0] * er[0] + er[1] * er[1] + er[2] * er[2])
    if th < 1e-4:
        coef = 1.0 / 12.0 + th * th / 720.0
    else:
        coef = 1.0 / (th * th) - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -er[2], er[1], er[2], -er[0], -er[1], er[0]
    Jli = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            kk = 0.0
            for c in range(3):
                kk += K[a, c] * K[c, b]
            Jli[a, b] = (1.0 if a == b else 0.0) - 0.5 * K[a, b] + coef * kk
    aw = np.empty(3)
    v = np.empty(3)
    wv = np.empty(3)
    for i in range(n):
        if fj < 0 or not anc[fj, i]:
            for a in range(6):
                J[a, i] = 0.0
            continue
        for a in range(3):
            aw[a] = R[i, a, 0] * axis[i, 0] + R[i, a, 1] * axis[i, 1] + R[i, a, 2] * axis[i, 2]
        if revolute[i]:
            d0, d1, d2 = pf[0] - p[i, 0], pf[1] - p[i, 1], pf[2] - p[i, 2]
            v[0], v[1], v[2] = aw[1] * d2 - aw[2] * d1, aw[2] * d0 - aw[0] * d2, aw[0] * d1 - aw[1] * d0
            for a in range(3):
                wv[a] = RtT[a, 0] * aw[0] + RtT[a, 1] * aw[1] + RtT[a, 2] * aw[2]
        else:
            v[0], v[1], v[2] = aw[0], aw[1], aw[2]
            wv[0] = wv[1] = wv[2] = 0.0
        for a in range(3):
            J[a, i] = w[a] * (RtT[a, 0] * v[0] + RtT[a, 1] * v[1] + RtT[a, 2] * v[2])
            J[3 + a, i] = w[3 + a] * (Jli[a, 0] * wv[0] + Jli[a, 1] * wv[1] + Jli[a, 2] * wv[2])


@njit(**JIT)
def _solve(M, b, x):
    """x = M⁻¹ b by Gaussian elimination with partial pivoting (M, b are overwritten); False if singular."""
    m = b.shape[0]
    for k in range(m):
        piv, big = k, abs(M[k, k])
        for i in range(k + 1, m):
            if abs(M[i, k]) > big:
                piv, big = i, abs(M[i, k])
        if big == 0.0 or not math.isfinite(big):
            return False
        if piv != k:
            for c in range(m):
                M[k, c], M[piv, c] = M[piv, c], M[k, c]
            b[k], b[piv] = b[piv], b[k]
        for i in range(k + 1, m):
            f = M[i, k] / M[k, k]
            if f != 0.0:
                for c in range(k, m):
                    M[i, c] -= f * M[k, c]
                b[i] -= f * b[k]
    for k in range(m - 1, -1, -1):
        acc = b[k]
        for c in range(k + 1, m):
            acc -= M[k, c] * x[c]
        x[k] = acc / M[k, k]
    return True


@njit(**JIT)
def _errors(ep, er, w):
    """Position and orientation error norms over the components whose weight is > 0."""
    pe = oe = 0.0
    for a in range(3):
        if w[a] > 0:
            pe += ep[a] * ep[a]
        if w[3 + a] > 0:
            oe += er[a] * er[a]
    return math.sqrt(pe), math.sqrt(oe)


@njit(**JIT)
def _lm_step(J, r, lam, q, lower, upper, dq):
    """(JᵀJ + λI) Δq = −Jᵀr, with joints on a limit that the step pushes further out held (their
    columns dropped, one active-set pass), so a joint resting on its limit does not stall the others."""
    n = q.shape[0]
    held = np.zeros(n, dtype=np.bool_)
    for rnd in range(2):
        H = np.empty((n, n))
        g = np.empty(n)
        for i in range(n):
            for k in range(i, n):
                acc = 0.0
                if not (held[i] or held[k]):
                    for a in range(6):
                        acc += J[a, i] * J[a, k]
                H[i, k] = H[k, i] = acc
            H[i, i] += lam
            acc = 0.0
            if not held[i]:
                for a in range(6):
                    acc += J[a, i] * r[a]
            g[i] = -acc
        _solve(H, g, dq)  # SPD (λ > 0): never singular
        any_block = False
        for i in range(n):
            if held[i]:
                dq[i] = 0.0
            elif (q[i] <= lower[i] + 1e-12 and dq[i] < 0) or (q[i] >= upper[i] - 1e-12 and dq[i] > 0):
                held[i] = True
                any_block = True
        if rnd == 1 or not any_block:
            break
    for i in range(n):
        if held[i]:
            dq[i] = 0.0


@njit(**JIT)
def _capped(scale, src, max_step, out):
    """out = scale · src, shortened to norm ``max_step`` if longer (the step-size safeguard)."""
    nrm = 0.0
    for i in range(src.shape[0]):
        out[i] = scale * src[i]
        nrm += out[i] * out[i]
    nrm = math.sqrt(nrm)
    if nrm > max_step:
        for i in range(src.shape[0]):
            out[i] *= max_step / nrm


@njit(**JIT)
def _clip(x, lower, upper, out):
    for i in range(x.shape[0]):
        out[i] = min(max(x[i], lower[i]), upper[i])


@njit(**JIT)
def solve_seed(method, q0, chain, fj, Fp, RtT, pt, w, lower, upper, tol_p, tol_r, lam0, max_step, max_it, trace):
    """One seed of ``method`` (LM, GAUSS_NEWTON, GRADIENT). Joint limits hold at every iterate.

    ``trace`` (length > max_it, or 0 to skip) receives the cost rᵀr of every evaluation, in order.
    Returns (q, converged, cost rᵀr, position error, orientation error, evaluations).
    """
    n = q0.shape[0]
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    q, qn, dq, g = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    r, rn = np.empty(6), np.empty(6)
    J, Jn = np.empty((6, n)), np.empty((6, n))
    ep, er, epn, ern = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    _clip(q0, lower, upper, q)
    evaluate(q, chain, fj, Fp, RtT, pt, w, True, R, p, r, J, ep, er)
    cost = 0.0
    for a in range(6):
        cost += r[a] * r[a]
    record = trace.shape[0] > max_it
    if record:
        trace[0] = cost
    it = 0
    lam, alpha = lam0, 1.0
    while it < max_it:
        pe, oe = _errors(ep, er, w)
        if pe <= tol_p and oe <= tol_r:
            break
        accepted = False
        if method == LM:
            _lm_step(J, r, lam, q, lower, upper, dq)
            tries, shrink = 1, 1.0
        elif method == GAUSS_NEWTON:  # Δq = −Jᵀ(JJᵀ + εI)⁻¹ r (minimum norm), capped, halved until the cost falls
            M = np.empty((6, 6))
            b = r.copy()
            y = np.empty(6)
            for a in range(6):
                for c in range(6):
                    acc = 0.0
                    for i in range(n):
                        acc += J[a, i] * J[c, i]
                    M[a, c] = acc
                M[a, a] += 1e-12
            if not _solve(M, b, y):
                break
            for i in range(n):
                acc = 0.0
                for a in range(6):
                    acc += J[a, i] * y[a]
                dq[i] = -acc
            tries, shrink = 10, 0.5
        else:  # gradient: Δq = −α Jᵀr, Armijo backtracking; α doubles after a success
            gg = 0.0
            for i in range(n):
                acc = 0.0
                for a in range(6):
                    acc += J[a, i] * r[a]
                g[i] = acc
                gg += acc * acc
            if gg < 1e-30:
                break
            tries, shrink = 30, 0.5
        if method == GAUSS_NEWTON:
            _capped(1.0, dq, max_step, dq)
        elif method == GRADIENT:
            _capped(-alpha, g, max_step, dq)
        step = 1.0
        for _ in range(tries):
            for i in range(n):
                qn[i] = min(max(q[i] + step * dq[i], lower[i]), upper[i])
            evaluate(qn, chain, fj, Fp, RtT, pt, w, True, R, p, rn, Jn, epn, ern)
            it += 1
            cn = 0.0
            for a in range(6):
                cn += rn[a] * rn[a]
            if record:
                trace[it] = cn
            ok = cn < cost
            if method == GRADIENT:
                armijo = 0.0
                for i in range(n):
                    armijo += g[i] * (qn[i] - q[i])
                ok = ok and cn <= cost + 2e-4 * armijo
            if ok:
                q, qn = qn, q
                r, rn = rn, r
                J, Jn = Jn, J
                ep, epn = epn, ep
                er, ern = ern, er
                cost = cn
                accepted = True
                break
            if method == GRADIENT:
                alpha /= 2.0
                _capped(-alpha, g, max_step, dq)
            else:
                step *= shrink
        if method == LM:
            if accepted:
                lam = max(lam / 3.0, 1e-12)
            else:
                lam *= 4.0
                if lam > 1e6:  # no descent direction left: a local minimum or a limit corner
                    break
        elif not accepted:
            break
        elif method == GRADIENT:
            alpha = min(alpha * 2.0, 1e6)
    pe, oe = _errors(ep, er, w)
    return q, pe <= tol_p and oe <= tol_r, cost, pe, oe, it


@njit(**JIT)
def lm_batch(seeds, n_seeds, chain, fj, Fp, targets, W, lower, upper, tol_p, tol_r, lam0, max_it, Q, conv, cost, pe, oe, its):
    """LM for every target i from its seeds[i, :n_seeds] in turn, until one converges; the outputs
    (Q, conv, cost, pe, oe, its) get the converged or else the lowest-cost result of each row."""
    k = targets.shape[0]
    empty = np.empty(0)
    for i in range(k):
        RtT = targets[i, :3, :3].T.copy()
        pt = targets[i, :3, 3].copy()
        w = W[i]
        cost[i] = np.inf
        its[i] = 0
        conv[i] = False
        for s in range(n_seeds):
            q, ok, c, e_p, e_o, it = solve_seed(
                LM, seeds[i, s], chain, fj, Fp, RtT, pt, w, lower, upper, tol_p, tol_r, lam0, 0.0, max_it, empty
            )
            its[i] += it
            if ok or c < cost[i]:
                Q[i], cost[i], pe[i], oe[i] = q, c, e_p, e_o
            if ok:
                conv[i] = True
                break

"""armopt's compiled inner loops (numba): forward kinematics of one serial chain, the IK solvers,
the collision checker's per-probe geometry, and the spline timing's fit.

An IK iteration or a continuous-check probe is a few hundred flops on 3×3 and 7×7 matrices; in
Python each numpy call costs more than its arithmetic (a single LM solve was ~0.3 ms, < 5 % of it
arithmetic). Compiled, a whole IK solve takes microseconds.

All kernels live in this one module on purpose: numba's on-disk cache (``cache=True``) is keyed
by the source file of the function compiled, so a kernel calling into another file could keep
stale machine code after that file changed. Only the first import on a machine pays the
compilation (~15 s); :func:`warm_up` triggers it.

``chain`` arguments are :attr:`armopt.kinematics.KinematicChain.kernel_arrays`; the arithmetic is
that of :meth:`armopt.kinematics.KinematicChain.joint_poses`, :mod:`armopt.ik.target` and
:class:`armopt.collision.CollisionChecker` (tested equal); the spline's is tested against scipy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True)


# ----------------------------------------------------------------------------- kinematics
@njit(**_JIT)
def joint_frames(q, chain, R, p):
    """World rotation R (n, 3, 3) and origin p (n, 3) of every joint frame at q (n,)."""
    parent, A, B, C, t, slide = chain[0], chain[1], chain[2], chain[3], chain[4], chain[5]
    L = np.empty((3, 3))
    lt = np.empty(3)
    for j in range(q.shape[0]):
        s, c1 = math.sin(q[j]), 1.0 - math.cos(q[j])
        for a in range(3):
            lt[a] = t[j, a] + q[j] * slide[j, a]
            for b in range(3):
                L[a, b] = A[j, a, b] + s * B[j, a, b] + c1 * C[j, a, b]
        pj = parent[j]
        if pj < 0:
            R[j] = L
            p[j] = lt
        else:
            for a in range(3):
                p[j, a] = p[pj, a]
                for b in range(3):
                    p[j, a] += R[pj, a, b] * lt[b]
                    acc = 0.0
                    for c in range(3):
                        acc += R[pj, a, c] * L[c, b]
                    R[j, a, b] = acc


@njit(**_JIT)
def frame_pose(R, p, fj, Fp, Rf, pf):
    """Pose Rf (3, 3), pf (3,) of a frame with placement Fp (4, 4) on joint fj (−1: the world)."""
    if fj < 0:
        for a in range(3):
            pf[a] = Fp[a, 3]
            for b in range(3):
                Rf[a, b] = Fp[a, b]
        return
    for a in range(3):
        pf[a] = p[fj, a]
        for b in range(3):
            pf[a] += R[fj, a, b] * Fp[b, 3]
            acc = 0.0
            for c in range(3):
                acc += R[fj, a, c] * Fp[c, b]
            Rf[a, b] = acc


# ----------------------------------------------------------------------------- IK
#: Method codes of :func:`solve_seed` (the order of :class:`armopt.ik.Method`).
LM, GAUSS_NEWTON, GRADIENT = 0, 1, 2


@njit(**_JIT)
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


@njit(**_JIT)
def evaluate(q, chain, fj, Fp, RtT, pt, w, jacobian, R, p, r, J, ep, er):
    """Fill r (6,) = w ⊙ [R_tᵀ(p_f − p_t); log(R_tᵀ R_f)], ep, er (unweighted) and, if ``jacobian``,
    J (6, n) = w ⊙ [R_tᵀ J_v; J_l⁻¹(e) R_tᵀ J_ω] (J_v, J_ω: the world-aligned frame Jacobian)."""
    axis, revolute, anc = chain[6], chain[7], chain[8]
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


@njit(**_JIT)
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


@njit(**_JIT)
def _errors(ep, er, w):
    """Position and orientation error norms over the components whose weight is > 0."""
    pe = oe = 0.0
    for a in range(3):
        if w[a] > 0:
            pe += ep[a] * ep[a]
        if w[3 + a] > 0:
            oe += er[a] * er[a]
    return math.sqrt(pe), math.sqrt(oe)


@njit(**_JIT)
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


@njit(**_JIT)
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


@njit(**_JIT)
def _clip(x, lower, upper, out):
    for i in range(x.shape[0]):
        out[i] = min(max(x[i], lower[i]), upper[i])


@njit(**_JIT)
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


@njit(**_JIT)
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


# ----------------------------------------------------------------------------- collision


@njit(**_JIT)
def _obstacle_sd(x, y, z, code, prm):
    """Signed distance of a point at local coordinates (x, y, z) to one obstacle (exact for
    primitives; a mesh's bounding sphere: a lower bound), as ``CollisionChecker._obstacle_sd``."""
    if code == 0:  # box
        qx, qy, qz = abs(x) - prm[0], abs(y) - prm[1], abs(z) - prm[2]
        ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
        return math.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, qy, qz), 0.0)
    if code == 1:  # sphere
        return math.sqrt(x * x + y * y + z * z) - prm[0]
    if code == 2:  # cylinder
        dr = math.sqrt(x * x + y * y) - prm[0]
        dz = abs(z) - prm[1]
        a, b = max(dr, 0.0), max(dz, 0.0)
        return math.sqrt(a * a + b * b) + min(max(dr, dz), 0.0)
    if code == 3:  # capsule
        zz = z - min(max(z, -prm[1]), prm[1])
        return math.sqrt(x * x + y * y + zz * zz) - prm[0]
    dx, dy, dz2 = x - prm[0], y - prm[1], z - prm[2]
    return math.sqrt(dx * dx + dy * dy + dz2 * dz2) - prm[3]


@njit(**_JIT)
def probe_bounds(
    Q,
    speed,
    chain,
    link_fj,
    link_Fp,
    sph_c,
    sph_r,
    ob_R,
    ob_t,
    ob_code,
    ob_prm,
    pairs,
    revolute,
    link_anc,
    lever,
    strict_anc,
    T,
    d_obs,
    d_self,
    lin,
    quad,
):
    """The geometry of one conservative-advancement step at configurations Q (A, n):

    * T (A, L, 4, 4): link frame poses;
    * d_obs (A, L, O): lower bounds of link–obstacle distances from the links' bounding spheres;
    * d_self (A, P): the same for the self-collision ``pairs`` (P, 2);
    * lin, quad (A, L): while the joints move at most speed (A, n) × δ from Q, no point of link l
      moves more than lin δ + quad δ² / 2 (its numpy reference is in tests/test_collision.py).
    """
    A, n = Q.shape
    L, S = sph_r.shape
    O = ob_code.shape[0]
    axis = chain[6]
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    Rf = np.empty((3, 3))
    pf = np.empty(3)
    C = np.empty((L, S, 3))
    aw = np.empty((n, 3))
    for a in range(A):
        joint_frames(Q[a], chain, R, p)
        for j in range(n):
            for c in range(3):
                aw[j, c] = R[j, c, 0] * axis[j, 0] + R[j, c, 1] * axis[j, 1] + R[j, c, 2] * axis[j, 2]
        for l in range(L):
            frame_pose(R, p, link_fj[l], link_Fp[l], Rf, pf)
            for r in range(3):
                for c in range(3):
                    T[a, l, r, c] = Rf[r, c]
                T[a, l, r, 3] = pf[r]
                T[a, l, 3, r] = 0.0
            T[a, l, 3, 3] = 1.0
            for s in range(S):
                for r in range(3):
                    C[l, s, r] = pf[r] + Rf[r, 0] * sph_c[l, s, 0] + Rf[r, 1] * sph_c[l, s, 1] + Rf[r, 2] * sph_c[l, s, 2]
            for o in range(O):
                best = np.inf
                for s in range(S):
                    d0, d1, d2 = C[l, s, 0] - ob_t[o, 0], C[l, s, 1] - ob_t[o, 1], C[l, s, 2] - ob_t[o, 2]
                    x = ob_R[o, 0, 0] * d0 + ob_R[o, 1, 0] * d1 + ob_R[o, 2, 0] * d2
                    y = ob_R[o, 0, 1] * d0 + ob_R[o, 1, 1] * d1 + ob_R[o, 2, 1] * d2
                    z = ob_R[o, 0, 2] * d0 + ob_R[o, 1, 2] * d1 + ob_R[o, 2, 2] * d2
                    best = min(best, _obstacle_sd(x, y, z, ob_code[o], ob_prm[o]) - sph_r[l, s])
                d_obs[a, l, o] = best
            # Motion bound: Σⱼ sⱼ Rⱼ with Rⱼ the spheres' largest distance from joint j's axis
            # (1 for a prismatic joint), and its growth Σⱼ sⱼ Σᵢ₍after j₎ sᵢ leverₗᵢ.
            acc_lin = 0.0
            acc_quad = 0.0
            for j in range(n):
                if link_anc[l, j] == 0.0:
                    continue
                if revolute[j]:
                    Rj = 0.0
                    for s in range(S):
                        r0, r1, r2 = C[l, s, 0] - p[j, 0], C[l, s, 1] - p[j, 1], C[l, s, 2] - p[j, 2]
                        along = r0 * aw[j, 0] + r1 * aw[j, 1] + r2 * aw[j, 2]
                        Rj = max(Rj, math.sqrt(max(r0 * r0 + r1 * r1 + r2 * r2 - along * along, 0.0)) + sph_r[l, s])
                    after = 0.0
                    for i in range(n):
                        if strict_anc[i, j] != 0.0:
                            after += speed[a, i] * lever[l, i]
                    acc_quad += speed[a, j] * after
                else:
                    Rj = 1.0
                acc_lin += speed[a, j] * Rj
            lin[a, l] = acc_lin
            quad[a, l] = acc_quad
        # Self pairs need both links' spheres: after every link of this configuration.
        for k in range(pairs.shape[0]):
            la, lb = pairs[k, 0], pairs[k, 1]
            best = np.inf
            for s in range(S):
                for t in range(S):
                    e0 = C[la, s, 0] - C[lb, t, 0]
                    e1 = C[la, s, 1] - C[lb, t, 1]
                    e2 = C[la, s, 2] - C[lb, t, 2]
                    best = min(best, math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - sph_r[la, s] - sph_r[lb, t])
            d_self[a, k] = best


# ----------------------------------------------------------------------------- timing


@njit(**_JIT)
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


@njit(**_JIT)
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


@njit(**_JIT)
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


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel for the argument types armopt passes, on
    a one-joint chain, so that the first real solve does not pay for it (the service calls this in
    each worker at start)."""
    eye = np.eye(3)[None]
    chain = (
        np.array([-1], dtype=np.int64),
        eye.copy(),
        np.zeros((1, 3, 3)),
        np.zeros((1, 3, 3)),
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        np.array([[0.0, 0.0, 1.0]]),
        np.array([True]),
        np.array([[True]]),
    )
    q, lo, hi, w = np.zeros(1), np.full(1, -1.0), np.ones(1), np.ones(6)
    Fp, RtT, pt = np.eye(4), np.eye(3), np.zeros(3)
    R, p, r, J, ep, er = np.empty((1, 3, 3)), np.empty((1, 3)), np.empty(6), np.empty((6, 1)), np.empty(3), np.empty(3)
    evaluate(q, chain, 0, Fp, RtT, pt, w, True, R, p, r, J, ep, er)
    for method in (LM, GAUSS_NEWTON, GRADIENT):
        solve_seed(method, q, chain, 0, Fp, RtT, pt, w, lo, hi, 1e-4, 1e-3, 1e-3, 0.5, 2, np.empty(0))
    Q, conv, cost, pe, oe, its = (
        np.empty((1, 1)),
        np.empty(1, dtype=np.bool_),
        np.empty(1),
        np.empty(1),
        np.empty(1),
        np.empty(1, dtype=np.int64),
    )
    lm_batch(np.zeros((1, 1, 1)), 1, chain, 0, Fp, np.eye(4)[None], w[None], lo, hi, 1e-4, 1e-3, 1e-3, 2, Q, conv, cost, pe, oe, its)
    W2, hh, cc = np.array([[0.0], [1.0]]), np.ones(1), np.empty((1, 4, 1))
    spline_fit(W2, np.ones(1), np.ones(1), hh, 1, 0.6, cc)
    one = np.ones((1, 1))
    probe_bounds(
        *(np.zeros((1, 1)), one, chain, np.zeros(1, dtype=np.int64), np.eye(4)[None], np.zeros((1, 1, 3)), one),
        *(np.eye(3)[None], np.zeros((1, 3)), np.zeros(1, dtype=np.int64), np.ones((1, 4))),
        *(np.zeros((0, 2), dtype=np.int64), np.array([True]), one, one, np.zeros((1, 1))),
        *(np.empty((1, 1, 4, 4)), np.empty((1, 1, 1)), np.empty((1, 0)), np.empty((1, 1)), np.empty((1, 1))),
    )

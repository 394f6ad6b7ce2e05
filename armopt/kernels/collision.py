"""The collision checker's compiled geometry: sphere lower bounds of link–obstacle and link–link
distances (the broad phase of :mod:`armopt.collision.broad_phase`) and the continuous check's
per-probe pass (:mod:`armopt.collision.path_check`).

Each link carries ``S`` bounding spheres (link frame) that contain its convex pieces; a sphere's
signed distance to an obstacle is closed form for primitives, and for a mesh obstacle the distance
to its bounding sphere, so every bound here is a lower bound on the exact distance. The tests hold
these kernels to a numpy reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from armopt.kernels._jit import JIT
from armopt.kernels.kinematics import ChainArrays, frame_pose, joint_frames, write_pose

#: Obstacle shape codes of :attr:`ObstacleArrays.code`.
BOX, SPHERE, CYLINDER, CAPSULE, MESH = 0, 1, 2, 3, 4


class LinkArrays(NamedTuple):
    """The collision bodies as arrays (L bodies, S spheres each).

    Attributes:
        chain: the kinematic tree. frame_joint: (L,) int64, the joint each body's frame rides on
            (−1: the world); placement: (L, 4, 4) the body frame on that joint.
        sphere_centers: (L, S, 3) [m], body frame; sphere_radii: (L, S) [m].
    """

    chain: ChainArrays
    frame_joint: np.ndarray
    placement: np.ndarray
    sphere_centers: np.ndarray
    sphere_radii: np.ndarray


class ObstacleArrays(NamedTuple):
    """O obstacles: R (O, 3, 3), t (O, 3) their world poses; code (O,) int64 (``BOX`` …);
    params (O, 4): box half sizes; sphere/cylinder/capsule radius and half length; mesh: its
    bounding sphere's centre (obstacle frame) and radius [m]."""

    R: np.ndarray
    t: np.ndarray
    code: np.ndarray
    params: np.ndarray


class MotionArrays(NamedTuple):
    """What bounds how fast the bodies move (see :func:`probe_bounds`).

    Attributes:
        self_pairs: (P, 2) int64 body pairs checked for self-collision.
        link_ancestors: (L, n) 1.0 where joint j moves body l.
        lever: (L, n) configuration-independent speed bound of body l per unit motion of joint j.
        strict_ancestors: (n, n) 1.0 at [i, j] where joint j comes before joint i.
    """

    self_pairs: np.ndarray
    link_ancestors: np.ndarray
    lever: np.ndarray
    strict_ancestors: np.ndarray


class SphereTree(NamedTuple):
    """Coarser spheres that contain a body's spheres, to skip pairs that are far apart.

    Attributes:
        body_sphere: (L, 4) per body, one sphere (centre in the body frame, radius [m]) containing its S spheres.
        link_sphere: (L, 4) per body, one sphere containing every piece of its link (same frame).
        self_pairs: (P, 2) int64 the body pairs; pair_order: (P,) int64 the pairs grouped by link
            pair, group_offsets: (G + 1,) int64 where each link pair's group starts in pair_order.

    A pair whose coarser spheres are farther apart than the query's ``cutoff`` gets that coarser
    gap (still a lower bound, and above the cutoff) instead of its S × S sphere gaps.
    """

    body_sphere: np.ndarray
    link_sphere: np.ndarray
    self_pairs: np.ndarray
    pair_order: np.ndarray
    group_offsets: np.ndarray


class ProbeOutput(NamedTuple):
    """Outputs of :func:`probe_bounds` at A configurations: T (A, L, 4, 4) body poses; d_obs
    (A, L, O) and d_self (A, P) sphere lower bounds; lin, quad (A, L) motion coefficients."""

    T: np.ndarray
    d_obs: np.ndarray
    d_self: np.ndarray
    lin: np.ndarray
    quad: np.ndarray


@njit(**JIT)
def _obstacle_sd(x, y, z, code, prm):
    """Signed distance of a point at local coordinates (x, y, z) to one obstacle (exact for
    primitives; a mesh's bounding sphere: a lower bound)."""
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


@njit(**JIT)
def _sphere_to_obstacles(cx, cy, cz, r, obstacles, out_row, first):
    """out_row[o] = min(out_row[o], sd(centre, o) − r) for every obstacle (set, if ``first``)."""
    ob_R, ob_t, code, prm = obstacles.R, obstacles.t, obstacles.code, obstacles.params
    for o in range(code.shape[0]):
        d0, d1, d2 = cx - ob_t[o, 0], cy - ob_t[o, 1], cz - ob_t[o, 2]
        x = ob_R[o, 0, 0] * d0 + ob_R[o, 1, 0] * d1 + ob_R[o, 2, 0] * d2
        y = ob_R[o, 0, 1] * d0 + ob_R[o, 1, 1] * d1 + ob_R[o, 2, 1] * d2
        z = ob_R[o, 0, 2] * d0 + ob_R[o, 1, 2] * d1 + ob_R[o, 2, 2] * d2
        d = _obstacle_sd(x, y, z, code[o], prm[o]) - r
        if first or d < out_row[o]:
            out_row[o] = d


@njit(**JIT)
def _pair_gap(C, r, la, lb):
    """Smallest gap between the spheres of bodies la and lb (centres C (L, S, 3), radii r (L, S))."""
    S = r.shape[1]
    best = np.inf
    for s in range(S):
        for t in range(S):
            e0 = C[la, s, 0] - C[lb, t, 0]
            e1 = C[la, s, 1] - C[lb, t, 1]
            e2 = C[la, s, 2] - C[lb, t, 2]
            best = min(best, math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - r[la, s] - r[lb, t])
    return best


@njit(**JIT)
def _body_to_obstacles(C, E, sph_r, er, l, obstacles, cutoff, out_row):
    """out_row[o]: lower bound of body l's distance to each obstacle from its S spheres (centres
    C (L, S, 3)), or from its one enclosing sphere (centre E (L, 3), radius er) where that is
    already beyond ``cutoff``."""
    _sphere_to_obstacles(E[l, 0], E[l, 1], E[l, 2], er, obstacles, out_row, True)
    O = out_row.shape[0]
    near = False
    for o in range(O):
        if out_row[o] <= cutoff:
            near = True
            break
    if not near:
        return
    best = np.empty(O)
    for s in range(sph_r.shape[1]):
        _sphere_to_obstacles(C[l, s, 0], C[l, s, 1], C[l, s, 2], sph_r[l, s], obstacles, best, s == 0)
    for o in range(O):
        if out_row[o] <= cutoff:
            out_row[o] = best[o]


@njit(**JIT)
def _gap(E, r, a, b):
    e0, e1, e2 = E[a, 0] - E[b, 0], E[a, 1] - E[b, 1], E[a, 2] - E[b, 2]
    return math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - r[a] - r[b]


@njit(**JIT)
def _self_bounds(C, sph_r, E, er, G, gr, tree, cutoff, out):
    """out (P,): lower bounds of every self pair's distance, coarse where beyond ``cutoff`` (see
    :class:`SphereTree`); E, er: the body spheres' world centres and radii; G, gr: the link spheres'."""
    pairs, order, off = tree.self_pairs, tree.pair_order, tree.group_offsets
    for g in range(off.shape[0] - 1):
        k0 = order[off[g]]
        link_gap = _gap(G, gr, pairs[k0, 0], pairs[k0, 1])
        for i in range(off[g], off[g + 1]):
            k = order[i]
            if link_gap > cutoff:
                out[k] = link_gap
                continue
            a, b = pairs[k, 0], pairs[k, 1]
            body_gap = _gap(E, er, a, b)
            out[k] = body_gap if body_gap > cutoff else _pair_gap(C, sph_r, a, b)


@njit(**JIT)
def _coarse_centres(T, tree, E, G):
    """World centres E (L, 3) of the body spheres and G (L, 3) of the link spheres at poses T (L, 4, 4)."""
    bs, ls = tree.body_sphere, tree.link_sphere
    for l in range(T.shape[0]):
        for r in range(3):
            E[l, r] = T[l, r, 3] + T[l, r, 0] * bs[l, 0] + T[l, r, 1] * bs[l, 1] + T[l, r, 2] * bs[l, 2]
            G[l, r] = T[l, r, 3] + T[l, r, 0] * ls[l, 0] + T[l, r, 1] * ls[l, 1] + T[l, r, 2] * ls[l, 2]


@njit(**JIT)
def _world_centres(T, sph_c, C):
    """C (L, S, 3): the spheres' world centres for body poses T (L, 4, 4)."""
    L, S = sph_c.shape[0], sph_c.shape[1]
    for l in range(L):
        for s in range(S):
            for r in range(3):
                C[l, s, r] = T[l, r, 3] + T[l, r, 0] * sph_c[l, s, 0] + T[l, r, 1] * sph_c[l, s, 1] + T[l, r, 2] * sph_c[l, s, 2]


@njit(**JIT)
def sphere_bounds(T, sph_c, sph_r, tree, obstacles, cutoff, d_obs, d_self):
    """Lower bounds at K poses T (K, L, 4, 4): d_obs (K, L, O) body–obstacle, d_self (K, P) for
    the tree's self pairs; exact sphere bounds up to ``cutoff`` [m], coarser beyond (see :class:`SphereTree`)."""
    K, L = T.shape[0], T.shape[1]
    S = sph_r.shape[1]
    C = np.empty((L, S, 3))
    E = np.empty((L, 3))
    G = np.empty((L, 3))
    er = tree.body_sphere[:, 3].copy()
    gr = tree.link_sphere[:, 3].copy()
    for k in range(K):
        _world_centres(T[k], sph_c, C)
        _coarse_centres(T[k], tree, E, G)
        for l in range(L):
            _body_to_obstacles(C, E, sph_r, er[l], l, obstacles, cutoff, d_obs[k, l])
        _self_bounds(C, sph_r, E, er, G, gr, tree, cutoff, d_self[k])


@njit(**JIT)
def swept_sphere_bounds(T, sph_c, sph_r, tree, obstacles, cutoff, d_obs):
    """Lower bounds d_obs (K − 1, L, O) of the distance from the swept hull of each body between
    consecutive poses T (K, L, 4, 4) to each obstacle: each sphere's two centres are covered by
    the sphere about their midpoint grown by half their distance (the body's enclosing sphere
    alone where that is beyond ``cutoff``)."""
    K, L = T.shape[0], T.shape[1]
    S = sph_r.shape[1]
    C0 = np.empty((L, S, 3))
    C1 = np.empty((L, S, 3))
    E0, E1, G = np.empty((L, 3)), np.empty((L, 3)), np.empty((L, 3))
    M = np.empty((L, S, 3))
    Em = np.empty((L, 3))
    rm = np.empty((L, S))
    er = np.empty(L)
    for k in range(K - 1):
        _world_centres(T[k], sph_c, C0)
        _world_centres(T[k + 1], sph_c, C1)
        _coarse_centres(T[k], tree, E0, G)
        _coarse_centres(T[k + 1], tree, E1, G)
        for l in range(L):
            for s in range(S):
                e0, e1, e2 = C1[l, s, 0] - C0[l, s, 0], C1[l, s, 1] - C0[l, s, 1], C1[l, s, 2] - C0[l, s, 2]
                rm[l, s] = sph_r[l, s] + math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) / 2.0
                for r in range(3):
                    M[l, s, r] = (C0[l, s, r] + C1[l, s, r]) / 2.0
            e0, e1, e2 = E1[l, 0] - E0[l, 0], E1[l, 1] - E0[l, 1], E1[l, 2] - E0[l, 2]
            er[l] = tree.body_sphere[l, 3] + math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) / 2.0
            for r in range(3):
                Em[l, r] = (E0[l, r] + E1[l, r]) / 2.0
        for l in range(L):
            _body_to_obstacles(M, Em, rm, er[l], l, obstacles, cutoff, d_obs[k, l])


@njit(**JIT)
def probe_bounds(Q, speed, links, tree, obstacles, motion, cutoff, out):
    """The geometry of one conservative-advancement step at configurations Q (A, n), into ``out``
    (:class:`ProbeOutput`):

    * T: body poses; d_obs, d_self: sphere lower bounds to the obstacles and between ``self_pairs``
      (exact sphere bounds up to ``cutoff`` [m], coarser beyond: :class:`SphereTree`);
    * lin, quad: while the joints move at most speed (A, n) × δ from Q, no point of body l moves
      more than lin δ + quad δ² / 2. With Rⱼ the spheres' largest distance from joint j's axis
      (1 for a prismatic joint): lin = Σⱼ sⱼ Rⱼ, quad = Σⱼ sⱼ Σᵢ₍after j₎ sᵢ leverₗᵢ (how fast Rⱼ grows).
    """
    A, n = Q.shape
    chain = links.chain
    sph_c, sph_r = links.sphere_centers, links.sphere_radii
    L, S = sph_r.shape
    axis, revolute = chain.axis, chain.revolute
    link_anc, lever, strict_anc = motion.link_ancestors, motion.lever, motion.strict_ancestors
    T, d_obs, d_self, lin, quad = out.T, out.d_obs, out.d_self, out.lin, out.quad
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    Rf = np.empty((3, 3))
    pf = np.empty(3)
    C = np.empty((L, S, 3))
    E = np.empty((L, 3))
    G = np.empty((L, 3))
    er = tree.body_sphere[:, 3].copy()
    gr = tree.link_sphere[:, 3].copy()
    aw = np.empty((n, 3))
    for a in range(A):
        joint_frames(Q[a], chain, R, p)
        for j in range(n):
            for c in range(3):
                aw[j, c] = R[j, c, 0] * axis[j, 0] + R[j, c, 1] * axis[j, 1] + R[j, c, 2] * axis[j, 2]
        for l in range(L):
            frame_pose(R, p, links.frame_joint[l], links.placement[l], Rf, pf)
            write_pose(Rf, pf, T[a, l])
            for s in range(S):
                for r in range(3):
                    C[l, s, r] = pf[r] + Rf[r, 0] * sph_c[l, s, 0] + Rf[r, 1] * sph_c[l, s, 1] + Rf[r, 2] * sph_c[l, s, 2]
        _coarse_centres(T[a], tree, E, G)
        for l in range(L):
            _body_to_obstacles(C, E, sph_r, er[l], l, obstacles, cutoff, d_obs[a, l])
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
        _self_bounds(C, sph_r, E, er, G, gr, tree, cutoff, d_self[a])  # needs every body's spheres


@njit(**JIT)
def point_distances(P, obstacles, out):
    """Signed distances out (N, O) from world points P (N, 3) to every obstacle (exact for
    primitives, a mesh's bounding sphere for meshes)."""
    for i in range(P.shape[0]):
        _sphere_to_obstacles(P[i, 0], P[i, 1], P[i, 2], 0.0, obstacles, out[i], True)


@njit(**JIT)
def support_points(T, vertices, offsets, segment, body, normal, p0, p1):
    """For each swept row i: the vertex of body ``body[i]``'s hull (vertices[offsets[l]:offsets[l + 1]],
    body frame) farthest along −normal[i] at the poses T[segment[i]] and T[segment[i] + 1]
    (K, L, 4, 4), in the world frame, into p0 and p1 (m, 3): where each end of the swept hull
    touches its support plane (the first such vertex on ties)."""
    for i in range(segment.shape[0]):
        l = body[i]
        for k in range(2):
            Tk = T[segment[i] + k, l]
            d0 = normal[i, 0] * Tk[0, 0] + normal[i, 1] * Tk[1, 0] + normal[i, 2] * Tk[2, 0]
            d1 = normal[i, 0] * Tk[0, 1] + normal[i, 1] * Tk[1, 1] + normal[i, 2] * Tk[2, 1]
            d2 = normal[i, 0] * Tk[0, 2] + normal[i, 1] * Tk[1, 2] + normal[i, 2] * Tk[2, 2]
            best, arg = np.inf, offsets[l]
            for v in range(offsets[l], offsets[l + 1]):
                x = vertices[v, 0] * d0 + vertices[v, 1] * d1 + vertices[v, 2] * d2
                if x < best:
                    best, arg = x, v
            out = p0 if k == 0 else p1
            for r in range(3):
                out[i, r] = Tk[r, 0] * vertices[arg, 0] + Tk[r, 1] * vertices[arg, 1] + Tk[r, 2] * vertices[arg, 2] + Tk[r, 3]


@njit(**JIT)
def step_radii(d_obs, d_self, rows, speed_obs, speed_self, A1, B2, margin, radius, row_min):
    """Per probe a (rows[a] its piece): the parameter radius its clearances clear, radius[a], and
    its smallest clearance, row_min[a]. Body l with clearance d (its smallest over the obstacles)
    may use up d − margin: it clears the larger of (d − margin) / speed_obs and the root of
    A1 δ + B2 δ² / 2 = d − margin; a self pair with clearance d clears (d − margin) / speed_self
    (speeds: (S, L) and (S, P) per piece; zero speed: inf). ``margin`` (a part of the check's
    contact tolerance) is then a clearance every point of the cleared interval keeps."""
    A, L, O = d_obs.shape
    P = d_self.shape[1]
    for a in range(A):
        s = rows[a]
        best_r = np.inf
        best_d = np.inf
        for l in range(L):
            d = np.inf
            for o in range(O):
                d = min(d, d_obs[a, l, o])
            best_d = min(best_d, d)
            dl = max(d - margin, 0.0)
            sp = speed_obs[s, l]
            r_lever = dl / sp if sp > 0 else np.inf
            disc = math.sqrt(A1[a, l] * A1[a, l] + 2.0 * B2[a, l] * dl)
            den = A1[a, l] + disc
            r_local = 2.0 * dl / den if den > 0 and math.isfinite(dl) else np.inf
            best_r = min(best_r, max(r_lever, r_local))
        for p in range(P):
            d = d_self[a, p]
            best_d = min(best_d, d)
            sp = speed_self[s, p]
            if sp > 0:
                best_r = min(best_r, max(d - margin, 0.0) / sp)
        radius[a] = best_r
        row_min[a] = best_d


@njit(**JIT)
def near_entries(d_obs, d_self, narrow, tol, refine_all):
    """The continuous check's triage of one batch of probes' sphere bounds (d_obs (A, L, O),
    d_self (A, P)): ``many`` when more than ``refine_all`` of them are at most ``narrow``; then the
    indices of those at most ``tol``, else of those at most max(narrow, tol), row-major: (m, 3) of
    d_obs and (k, 2) of d_self. Every bound within ``tol`` is listed either way. One pass instead
    of numpy's comparison, count and nonzero over Baxter's ~5,700 bounds per probe."""
    A, L, O = d_obs.shape
    P = d_self.shape[1]
    obs_narrow = obs_tol = self_narrow = self_tol = 0
    for a in range(A):
        for l in range(L):
            for o in range(O):
                obs_narrow += d_obs[a, l, o] <= narrow
                obs_tol += d_obs[a, l, o] <= tol
        for p in range(P):
            self_narrow += d_self[a, p] <= narrow
            self_tol += d_self[a, p] <= tol
    many = obs_narrow + self_narrow > refine_all
    by_tol = many or tol > narrow
    bound = tol if by_tol else narrow
    m, k = (obs_tol, self_tol) if by_tol else (obs_narrow, self_narrow)
    obs = np.empty((m, 3), dtype=np.int64)
    pairs = np.empty((k, 2), dtype=np.int64)
    m = k = 0
    for a in range(A):
        for l in range(L):
            for o in range(O):
                if d_obs[a, l, o] <= bound:
                    obs[m, 0], obs[m, 1], obs[m, 2] = a, l, o
                    m += 1
    for a in range(A):
        for p in range(P):
            if d_self[a, p] <= bound:
                pairs[k, 0], pairs[k, 1] = a, p
                k += 1
    return many, obs, pairs


@njit(**JIT)
def body_step(d, speed, a1, b2):
    """The parameter radius a body's clearance ``d`` clears: the larger of the lever bound's
    d / speed and the local bound's root of a1 δ + b2 δ² / 2 = d (inf with nothing to hit)."""
    dl = max(d, 0.0)
    r_lever = dl / speed if speed > 0 else np.inf
    disc = math.sqrt(a1 * a1 + 2.0 * b2 * dl)
    den = a1 + disc
    r_local = 2.0 * dl / den if den > 0 and math.isfinite(dl) else np.inf
    return max(r_lever, r_local)


@njit(**JIT)
def refine_candidates(d_obs, d_self, sp_obs, sp_self, A1, B2, tol, narrow):
    """The bounds :meth:`armopt.collision.path_check.PathValidator.refine` may replace: per probe
    a, those in (tol, narrow] whose step (:func:`body_step`; a self pair's d / speed) is below
    ``fixed[a]``, the smallest step of every other bound; sorted by step (stable: ties by key),
    probe a's at offsets[a]:offsets[a + 1]. A key is l·O + o for a body–obstacle bound and
    L·O + p for a self pair. Returns (offsets (A + 1,), keys, steps, fixed (A,))."""
    A, L, O = d_obs.shape
    P = d_self.shape[1]
    n_obs = L * O
    fixed = np.full(A, np.inf)
    r_obs = np.empty((A, L, O))
    r_self = np.empty((A, P))
    for a in range(A):
        f = np.inf
        for l in range(L):
            for o in range(O):
                r = body_step(d_obs[a, l, o], sp_obs[a, l], A1[a, l], B2[a, l])
                r_obs[a, l, o] = r
                if not (d_obs[a, l, o] > tol and d_obs[a, l, o] <= narrow):
                    f = min(f, r)
        for p in range(P):
            sp = sp_self[a, p]
            r = max(d_self[a, p], 0.0) / sp if sp > 0 else np.inf
            r_self[a, p] = r
            if not (d_self[a, p] > tol and d_self[a, p] <= narrow):
                f = min(f, r)
        fixed[a] = f
    offsets = np.zeros(A + 1, dtype=np.int64)
    for a in range(A):
        c = 0
        for l in range(L):
            for o in range(O):
                if d_obs[a, l, o] > tol and d_obs[a, l, o] <= narrow and r_obs[a, l, o] < fixed[a]:
                    c += 1
        for p in range(P):
            if d_self[a, p] > tol and d_self[a, p] <= narrow and r_self[a, p] < fixed[a]:
                c += 1
        offsets[a + 1] = offsets[a] + c
    keys = np.empty(offsets[A], dtype=np.int64)
    steps = np.empty(offsets[A])
    for a in range(A):
        c = offsets[a]
        for l in range(L):
            for o in range(O):
                if d_obs[a, l, o] > tol and d_obs[a, l, o] <= narrow and r_obs[a, l, o] < fixed[a]:
                    keys[c], steps[c] = l * O + o, r_obs[a, l, o]
                    c += 1
        for p in range(P):
            if d_self[a, p] > tol and d_self[a, p] <= narrow and r_self[a, p] < fixed[a]:
                keys[c], steps[c] = n_obs + p, r_self[a, p]
                c += 1
        s, e = offsets[a], offsets[a + 1]
        order = np.argsort(steps[s:e], kind="mergesort")
        keys[s:e] = keys[s:e][order]
        steps[s:e] = steps[s:e][order]
    return offsets, keys, steps, fixed


@njit(**JIT)
def winding_number(vertices, faces, p):
    """Generalized winding number of a triangle mesh (vertices (V, 3), faces (F, 3) int64) at
    point p (3,): the sum of the triangles' signed solid angles over 4π (Van Oosterom and
    Strackee's formula); 1 inside a closed outward mesh, 0 outside. One pass over the faces
    (numpy's took ~3 ms a call on a UR5 link's mesh, with a dozen temporaries)."""
    total = 0.0
    for f in range(faces.shape[0]):
        i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = vertices[i, 0] - p[0], vertices[i, 1] - p[1], vertices[i, 2] - p[2]
        bx, by, bz = vertices[j, 0] - p[0], vertices[j, 1] - p[1], vertices[j, 2] - p[2]
        cx, cy, cz = vertices[k, 0] - p[0], vertices[k, 1] - p[1], vertices[k, 2] - p[2]
        la = math.sqrt(ax * ax + ay * ay + az * az)
        lb = math.sqrt(bx * bx + by * by + bz * bz)
        lc = math.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la + (cx * ax + cy * ay + cz * az) * lb
        total += 2.0 * math.atan2(det, den)
    return total / (4.0 * math.pi)

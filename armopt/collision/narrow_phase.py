"""Narrow phase: exact signed distances between convex bodies and obstacles (coal's GJK/EPA), the
swept-hull distances of TrajOpt's continuous term, and the yes/no verdicts on the exact geometry.

* **Discrete**: signed distance between each body's convex piece and an obstacle (or another
  body), negative in penetration, with witness points and the contact normal.
* **Swept** (TrajOpt's continuous term): the distance from the convex hull of a body at two
  consecutive waypoints to each obstacle, with the support points at both ends and the split α of
  the gradient between the two waypoints (Schulman et al. 2014, §IV-B). The swept hull uses the
  body's reduced hull, rounded so that it stays conservative.
* **Exact**: where a piece finds a contact, the link's exact geometry (triangle meshes as coal BVH
  models) decides before anything is called a collision (the pieces contain the mesh).

Every coal query goes through a functor a :class:`NarrowPhase` owns, never coal's free function:
that one keeps solver state between calls in the process (one penetrating box–box query anywhere
changed every later distance in its last bits, and a plan's waypoints by up to mrad), so results
would depend on what the process computed before. A checker's own functors see only its own calls.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import coal
import numpy as np

from armopt.collision.broad_phase import sphere_bounds, swept_bounds
from armopt.collision.geometry import REDUCED_HULL_VERTICES, coal_convex
from armopt.collision.model import CollisionModel
from armopt.collision.obstacles import ObstacleSet
from armopt.kernels import collision as ck


@dataclass(frozen=True)
class Contacts:
    """Discrete distances, one row per (waypoint, link, other body) pair within the query distance.

    Attributes:
        waypoint: (m,) index of the configuration.
        link: (m,) index into ``checker.link_names`` (one entry per convex body: a link's pieces share its name).
        other: (m,) index into ``checker.obstacle_names``, or into ``link_names`` where ``other_is_link``.
        other_is_link: (m,) True for self-collision pairs.
        distance: (m,) signed distance [m], negative in penetration.
        point: (m, 3) witness point on the link, world frame [m].
        other_point: (m, 3) witness point on the other body [m].
        normal: (m, 3) unit normal pointing from the other body towards the link: moving ``point``
            along it increases the distance (to first order, d ≈ d₀ + nᵀ δp).
    """

    waypoint: np.ndarray
    link: np.ndarray
    other: np.ndarray
    other_is_link: np.ndarray
    distance: np.ndarray
    point: np.ndarray
    other_point: np.ndarray
    normal: np.ndarray

    def __len__(self) -> int:
        return len(self.distance)


@dataclass(frozen=True)
class SweptContacts:
    """Swept-hull distances, one row per (segment, link, obstacle) within the query distance.

    Attributes:
        segment: (m,) the segment from waypoint ``segment`` to ``segment + 1``.
        link, obstacle: (m,) indices.
        distance: (m,) signed distance of the swept hull [m].
        point: (m, 3) witness point on the swept hull [m]; normal: (m, 3) as in :class:`Contacts`.
        point0, point1: (m, 3) the link's support points towards the obstacle at both waypoints.
        alpha: (m,) share of the gradient that goes to the first pose, ‖p1 − p‖ / (‖p1 − p‖ + ‖p0 − p‖).
        u0, u1: (m,) where on the segment the hull's two poses are (0 and 1 without substeps; with
            ``substeps=k``, sub-segment i spans [i/k, (i+1)/k]).
    """

    segment: np.ndarray
    link: np.ndarray
    obstacle: np.ndarray
    distance: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    point0: np.ndarray
    point1: np.ndarray
    alpha: np.ndarray
    u0: np.ndarray | None = None
    u1: np.ndarray | None = None

    def __post_init__(self):
        if self.u0 is None:  # one hull per segment: its two waypoints
            object.__setattr__(self, "u0", np.zeros(len(self.distance)))
            object.__setattr__(self, "u1", np.ones(len(self.distance)))

    def __len__(self) -> int:
        return len(self.distance)


@dataclass(frozen=True)
class TrajectoryDistances:
    """Everything the optimizer needs at one trajectory, from one call.

    Attributes:
        discrete: at every waypoint (obstacles and self-collision).
        swept: over every segment (obstacles).
        min_waypoint: (T,) smallest distance found at each waypoint; ``inf`` if nothing is within the query distance.
        min_segment: (T − 1,) the same for each segment's swept hull.
        pairs_evaluated: narrow-phase calls made.
    """

    discrete: Contacts
    swept: SweptContacts
    min_waypoint: np.ndarray
    min_segment: np.ndarray
    pairs_evaluated: int


class NarrowPhase:
    """coal queries for one checker: functors per body–obstacle pair and per swept hull–obstacle
    pair (both rebuilt with the obstacles), per self pair, and the scratch swept hulls (their points
    are rewritten per segment)."""

    def __init__(self, model: CollisionModel, obstacles: ObstacleSet):
        self.model = model
        self._swept: list = [None] * model.n_bodies  # (hull, its points as a writable view), made on first use
        self._req = coal.DistanceRequest()
        self._req.enable_signed_distance = True
        self._res = coal.DistanceResult()
        self._identity = coal.Transform3s()
        # Scratch coal transforms, one per body, rewritten to each pose queried (setting one costs
        # half of making one, and the narrow phase makes about a million per Fetch plan).
        self._body_tf = [coal.Transform3s() for _ in range(model.n_bodies)]
        self._scratch = (coal.Transform3s(), coal.Transform3s())
        # Functors made on first use (Baxter has 3437 self pairs, most never near): each sees only
        # its own pair's calls either way.
        self._self_fn: list = [None] * len(model.pair_list)
        self._self_index = {pair: k for k, pair in enumerate(model.pair_list)}
        self.set_obstacles(obstacles)

    def reset(self) -> None:
        """Forget every functor (made again on first use): coal's distance functors keep warm-start
        state between calls, so without this a query's last digits depend on the queries before."""
        self._self_fn = [None] * len(self.model.pair_list)
        self.set_obstacles(self.obstacles)

    def swept_hull(self, l: int):
        """Body l's scratch swept hull (its reduced hull at two poses, rounded by its margin) and
        a writable view of its points, rewritten per segment."""
        entry = self._swept[l]
        if entry is None:
            red = self.model.reduced_padded[l]
            hull = coal_convex(np.vstack([red, red]), np.array([(0, 1, 2)]))
            hull.setSweptSphereRadius(float(self.model.reduced_margin[l]))
            entry = self._swept[l] = (hull, hull.points())
        return entry

    def set_obstacles(self, obstacles: ObstacleSet) -> None:
        """Use ``obstacles`` from now on (one coal functor per body–obstacle pair and per swept hull–obstacle
        pair: cheaper per call than coal.distance)."""
        self.obstacles = obstacles
        self._obstacle_fn = [[None] * len(obstacles) for _ in self.model.shapes]
        self._swept_fn = [[None] * len(obstacles) for _ in self.model.shapes]

    def obstacle_fn(self, l: int, o: int):
        """The coal functor of body l and obstacle o."""
        fn = self._obstacle_fn[l][o]
        if fn is None:
            fn = self._obstacle_fn[l][o] = coal.ComputeDistance(self.model.shapes[l], self.obstacles.shapes[o])
        return fn

    def self_fn(self, k: int):
        """The coal functor of self pair k."""
        fn = self._self_fn[k]
        if fn is None:
            a, b = self.model.pair_list[k]
            fn = self._self_fn[k] = coal.ComputeDistance(self.model.shapes[a], self.model.shapes[b])
        return fn

    # ------------------------------------------------------------------ single pairs
    def distance(self, fn, tf1, tf2) -> float:
        """The signed distance alone (no witness points read back: the exact check's probes and the
        branch and bound need only the number)."""
        res = self._res
        res.clear()
        return fn(tf1, tf2, self._req, res)

    def body_obstacle(self, T_body: np.ndarray, l: int, o: int) -> float:
        """Signed distance of body l at pose T_body (4, 4) to obstacle o [m]."""
        fn = self._obstacle_fn[l][o]
        tf = self._scratch[0]
        tf.setTransform(T_body[:3, :3], T_body[:3, 3])
        return self.distance(self.obstacle_fn(l, o) if fn is None else fn, tf, self.obstacles.transforms[o])

    def body_body(self, T: np.ndarray, a: int, b: int, pair: int | None = None) -> float:
        """Signed distance between bodies a and b at poses T (L, 4, 4) [m] (``pair``: its index in the self pairs)."""
        tf_a, tf_b = self._scratch
        tf_a.setTransform(T[a, :3, :3], T[a, :3, 3])
        tf_b.setTransform(T[b, :3, :3], T[b, :3, 3])
        return self.distance(self._self_fn_for(a, b) if pair is None else self.self_fn(pair), tf_a, tf_b)

    def _transforms(self, T: np.ndarray) -> Callable[[int, int], coal.Transform3s]:
        """``tf(k, l)``: body l's pose T[k, l] (T (K, L, 4, 4)) as its scratch coal transform, set
        again only when k changes (queries in k order set each pose once)."""
        pool, at = self._body_tf, [-1] * T.shape[1]  # body l's scratch transform holds its pose at k = at[l]

        def tf(k: int, l: int) -> coal.Transform3s:
            out = pool[l]
            if at[l] != k:
                out.setTransform(T[k, l, :3, :3], T[k, l, :3, 3])
                at[l] = k
            return out

        return tf

    def listed(self, T: np.ndarray, obs: list, pairs: list, d_obs: np.ndarray, d_self: np.ndarray) -> None:
        """The pieces' distances of the listed entries, written into d_obs (A, L, O) and d_self
        (A, P) (``obs``: (a, l, o) and ``pairs``: (a, p), row-major; T (A, L, 4, 4) the body poses
        of probe a): :meth:`body_obstacle` and :meth:`body_body` of each, with each body pose
        made a coal transform once per probe."""
        tf = self._transforms(T)
        res, req = self._res, self._req
        clear = res.clear
        fns, ob_tf = self._obstacle_fn, self.obstacles.transforms
        for a, l, o in obs:
            fn = fns[l][o]
            if fn is None:
                fn = self.obstacle_fn(l, o)
            clear()
            d_obs[a, l, o] = fn(tf(a, l), ob_tf[o], req, res)
        pair_list, self_fns = self.model.pair_list, self._self_fn
        for a, p in pairs:
            i, j = pair_list[p]
            fn = self_fns[p]
            if fn is None:
                fn = self.self_fn(p)
            clear()
            d_self[a, p] = fn(tf(a, i), tf(a, j), req, res)

    def _self_fn_for(self, a: int, b: int):
        k = self._self_index.get((a, b))
        if k is not None:
            return self.self_fn(k)
        return coal.ComputeDistance(self.model.shapes[a], self.model.shapes[b])

    # ------------------------------------------------------------------ batched
    def discrete(self, T: np.ndarray, max_distance: float) -> tuple[Contacts, int]:
        """Every body–obstacle and self pair within ``max_distance`` at body poses T (K, L, 4, 4), and
        the narrow-phase calls made. (The loop is the optimizer's inner loop: a pair's witness points
        are read back only when it is within the distance, and each body pose becomes a coal
        transform once.)"""
        tf = self._transforms(T)
        rows: list[tuple] = []
        points, other_points, normals = [], [], []
        res, req = self._res, self._req
        clear, nearest1, nearest2 = res.clear, res.getNearestPoint1, res.getNearestPoint2

        lb, lbs = sphere_bounds(self.model, self.obstacles, T, max_distance)
        hits = np.nonzero(lb <= max_distance)
        calls = len(hits[0])
        fns, ob_tf = self._obstacle_fn, self.obstacles.transforms
        for t, l, o in zip(*(h.tolist() for h in hits)):
            fn = fns[l][o]
            if fn is None:
                fn = self.obstacle_fn(l, o)
            clear()
            d = fn(tf(t, l), ob_tf[o], req, res)
            if d <= max_distance:
                rows.append((t, l, o, False, d))
                points.append(nearest1())
                other_points.append(nearest2())
                normals.append(-res.normal)  # (a view of the result's memory: negating copies it)
        if lbs.shape[1]:
            hits = np.nonzero(lbs <= max_distance)
            calls += len(hits[0])
            pairs, self_fns = self.model.pair_list, self._self_fn
            for t, p in zip(*(h.tolist() for h in hits)):
                a, b = pairs[p]
                fn = self_fns[p]
                if fn is None:
                    fn = self.self_fn(p)
                clear()
                d = fn(tf(t, a), tf(t, b), req, res)
                if d <= max_distance:
                    rows.append((t, a, b, True, d))
                    points.append(nearest1())
                    other_points.append(nearest2())
                    normals.append(-res.normal)
        return _contacts(rows, points, other_points, normals), calls

    def swept(self, T: np.ndarray, max_distance: float) -> tuple[SweptContacts, int]:
        """Swept-hull distances within ``max_distance`` between consecutive body poses T (K, L, 4, 4)."""
        model, obstacles = self.model, self.obstacles
        if T.shape[0] < 2 or not len(obstacles):
            return _swept_contacts([]), 0
        hits = np.nonzero(swept_bounds(model, obstacles, T, max_distance) <= max_distance)
        if len(hits[0]) == 0:
            return _swept_contacts([]), 0
        # Reduced-hull vertices of the bodies hit at every waypoint, in the world frame: (T, B, 16, 3).
        bodies, column = np.unique(hits[1], return_inverse=True)
        Tb = T[:, bodies]
        W = np.matmul(model.reduced_padded[bodies], Tb[..., :3, :3].transpose(0, 1, 3, 2)) + Tb[..., None, :3, 3]
        seg, link, obst, dist, pts, nrm = [], [], [], [], [], []
        r = REDUCED_HULL_VERTICES
        res, req, identity, swept_fns = self._res, self._req, self._identity, self._swept_fn
        for s, l, o, b in zip(*(h.tolist() for h in hits), column.tolist()):
            hull, buf = self.swept_hull(l)
            buf[:r] = W[s, b]
            buf[r:] = W[s + 1, b]
            res.clear()
            fn = swept_fns[l][o]
            if fn is None:
                fn = swept_fns[l][o] = coal.ComputeDistance(hull, obstacles.shapes[o])
            d = fn(identity, obstacles.transforms[o], req, res)
            if d <= max_distance:  # witnesses read back only for the pairs kept
                seg.append(s)
                link.append(l)
                obst.append(o)
                dist.append(d)
                pts.append(res.getNearestPoint1())
                nrm.append(-res.normal)
        if not seg:
            return _swept_contacts([]), len(hits[0])
        s_, l_ = np.array(seg, dtype=np.int64), np.array(link, dtype=np.int64)
        p, n = np.array(pts), np.array(nrm)
        # Support points of the full hull towards the obstacle (along -n) at both waypoints.
        p0, p1 = np.empty((len(s_), 3)), np.empty((len(s_), 3))
        ck.support_points(np.ascontiguousarray(T), model.vertices_flat, model.vertex_offsets, s_, l_, np.ascontiguousarray(n), p0, p1)
        a = np.linalg.norm(p1 - p, axis=1)
        b = np.linalg.norm(p0 - p, axis=1)
        alpha = np.where(a + b > 1e-12, a / np.maximum(a + b, 1e-12), 0.5)
        return SweptContacts(s_, l_, np.array(obst), np.array(dist), p, n, p0, p1, alpha), len(hits[0])

    def min_distance(self, T: np.ndarray) -> float:
        """Smallest signed distance over every checked pair at body poses T (L, 4, 4), by branch and
        bound on the sphere bounds (``inf`` with nothing to check)."""
        d_obs, d_self = sphere_bounds(self.model, self.obstacles, T[None])
        lb = np.concatenate([d_obs[0].ravel(), d_self[0]])
        if lb.size == 0:
            return float("inf")
        L, O = self.model.n_bodies, len(self.obstacles)
        pairs = self.model.self_pairs
        best = float("inf")
        for idx in np.argsort(lb):
            if lb[idx] >= best:
                break  # no remaining pair can be closer
            if idx < L * O:
                l, o = divmod(int(idx), O)
                d = self.body_obstacle(T[l], l, o)
            else:
                k = int(idx) - L * O
                d = self.body_body(T, int(pairs[k, 0]), int(pairs[k, 1]), k)
            best = min(best, d)
        return float(best)

    # ------------------------------------------------------------------ exact geometry
    def exact(self, T: np.ndarray, l: int, o: int, other_is_link: bool, margin: float, distance: bool = True) -> float:
        """Exact clearance of body l's link and obstacle o (or body o's link) at body poses T (L, 4, 4):
        0.0 when closer than ``margin`` (surfaces within it, or one wholly inside the other), else their
        exact surface distance (> margin). A body without exact geometry answers with its piece. With
        ``distance=False`` a free pair answers just above ``margin`` (a yes/no query)."""
        ex = self.model.exact[l]
        ex_o = self.model.exact[o] if other_is_link else None
        if ex is None or (other_is_link and ex_o is None):
            return self.body_body(T, l, o) if other_is_link else self.body_obstacle(T[l], l, o)
        if ex_o is not None:
            others = [(shape, T[o] @ T_le) for shape, T_le in ex_o.shapes()]
        else:
            others = [(self.obstacles.shapes[o], self.obstacles.obstacles[o].T_world_obstacle)]
        shapes = [(shape, T[l] @ T_le) for shape, T_le in ex.shapes()]
        if surfaces_within(shapes, others, margin):
            return 0.0
        # No surface contact: still a collision if one body lies wholly inside the other.
        if ex_o is not None:
            inside = ex.contains_point(_inv_apply(T[l], _apply(T[o], ex_o.reference_point()))) or ex_o.contains_point(
                _inv_apply(T[o], _apply(T[l], ex.reference_point()))
            )
        else:
            inside = ex.contains_point(_inv_apply(T[l], self.obstacles.reference_point(o)))
        if inside:
            return 0.0
        free = float(np.nextafter(margin, np.inf))
        return max(surface_distance(shapes, others), free) if distance else free


def _tf(T: np.ndarray) -> coal.Transform3s:
    return coal.Transform3s(T[:3, :3], T[:3, 3])


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (in the frame) in the world, with T = T_world_frame."""
    return T[:3, :3] @ p + T[:3, 3]


def _inv_apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (world) in the frame T_world_frame."""
    return T[:3, :3].T @ (p - T[:3, 3])


def surfaces_within(shapes: list, others: list, margin: float) -> bool:
    """True if any pair of (coal shape, T_world_shape) from the two lists is closer than ``margin``
    [m]: coal's boolean collide with a security margin, exact for BVH models and primitives."""
    req = coal.CollisionRequest()
    req.security_margin = float(margin)
    for shape, T in shapes:
        tf = _tf(T)
        for other, T_o in others:
            if coal.collide(shape, tf, other, _tf(T_o), req, coal.CollisionResult()):
                return True
    return False


def surface_distance(shapes: list, others: list) -> float:
    """Smallest distance [m] between two lists of separated (coal shape, T_world_shape): coal's
    distance, exact for separated BVH models and primitives (not a depth: call it on free pairs)."""
    req = coal.DistanceRequest()
    best = float("inf")
    for shape, T in shapes:
        tf = _tf(T)
        for other, T_o in others:
            best = min(best, coal.distance(shape, tf, other, _tf(T_o), req, coal.DistanceResult()))
    return best


def _contacts(rows: list[tuple], points: list, other_points: list, normals: list) -> Contacts:
    """Contacts from (waypoint, link, other, other_is_link, distance) rows and their witnesses."""
    if not rows:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, dtype=np.int64)
        return Contacts(zi, zi, zi, np.zeros(0, bool), np.zeros(0), z3, z3, z3)
    t, l, o, s, d = zip(*rows)
    return Contacts(
        np.array(t), np.array(l), np.array(o), np.array(s), np.array(d), np.array(points), np.array(other_points), np.array(normals)
    )


def substep_configurations(Q: np.ndarray, k: int) -> np.ndarray:
    """(k (T − 1) + 1, n): every waypoint and k − 1 evenly spaced configurations between each pair."""
    u = np.arange(k) / k
    inner = Q[:-1, None, :] + u[None, :, None] * (Q[1:] - Q[:-1])[:, None, :]
    return np.vstack([inner.reshape(-1, Q.shape[1]), Q[-1:]])


def _swept_contacts(rows: list[tuple]) -> SweptContacts:
    if not rows:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, dtype=np.int64)
        return SweptContacts(zi, zi, zi, np.zeros(0), z3, z3, z3, z3, np.zeros(0))
    s, l, o, d, p, n, p0, p1, a = zip(*rows)
    return SweptContacts(
        np.array(s), np.array(l), np.array(o), np.array(d), np.array(p), np.array(n), np.array(p0), np.array(p1), np.array(a)
    )

"""Signed distances between a robot and a scene: discrete, swept (TrajOpt's cast hull) and exact continuous.

Three levels, each batched over a whole trajectory:

* **Broad phase** (numpy, vectorized): a lower bound on every link–obstacle and link–link distance
  from each link's bounding sphere and closed-form point–obstacle signed distances. Pairs whose
  bound exceeds the query distance are never passed to coal.
* **Narrow phase** (coal's GJK/EPA): exact signed distance between each link's convex hull and an
  obstacle (or another link), negative in penetration, with witness points and the contact normal.
* **Swept** (TrajOpt's continuous term): the distance from the convex hull of a link at two
  consecutive waypoints to each obstacle, with the support points at both ends and the split α of
  the gradient between the two waypoints (Schulman et al. 2014, §IV-B). The swept hull uses the
  link's reduced hull, rounded so that it stays conservative.

:meth:`CollisionChecker.check_path` is the independent, exact continuous check: conservative
advancement along each joint-space segment, with a bound on how far any point of a link can move
per unit of joint motion, so no collision between waypoints can be missed (up to ``tolerance``).

A link is one or more convex *bodies* (pieces of it, :mod:`armopt.collision.robot_geometry`), each
with its link's frame and joint; pieces of one link are never checked against each other, and contacts
name the link. The pieces contain the link's mesh, so they never miss a contact; where they find one,
the yes/no verdicts (:meth:`CollisionChecker.in_collision`, :meth:`CollisionChecker.check_path`,
:meth:`CollisionChecker.check_trajectory`) ask the exact geometry (triangle meshes as coal BVH models)
before calling it a collision.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import coal
import numpy as np

from armopt import kernels
from armopt._validate import positive_float
from armopt.collision.geometry import REDUCED_HULL_VERTICES, SLAB_SPHERES, coal_box, coal_convex
from armopt.errors import InvalidInputError
from armopt.scene import Obstacle, Scene, Shape

if TYPE_CHECKING:
    from armopt.robot import Robot

#: Clearance [m] below which a configuration or a motion counts as in collision, for every verdict
#: (the planner's start/goal screen, IK's collision rejection, the exact path check): the exact
#: continuous check can certify a motion only where it keeps some clearance, so a start 0 < d ≤ this
#: from contact is refused at once rather than after seconds of attempts that cannot validate.
CONTACT_TOLERANCE = 1e-4
#: Default query distance [m]: pairs farther apart than this are not reported.
DEFAULT_MAX_DISTANCE = 0.05
#: Conservative advancement places each probe this fraction of the last cleared radius beyond
#: the cleared prefix (the probe clears both ways; 1 − this is the slack for falling clearance).
_LOOK_AHEAD = 0.6
_SHAPE_CODE = {Shape.BOX: 0, Shape.SPHERE: 1, Shape.CYLINDER: 2, Shape.CAPSULE: 3, Shape.MESH: 4}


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


@dataclass(frozen=True)
class PathCheck:
    """Result of the exact continuous check of a joint-space polyline.

    Attributes:
        collision_free: no point of the motion is closer than ``tolerance`` to a collision.
        segment: first colliding segment (None if free); fraction: where on it, in [0, 1].
        distance: the distance found there [m]; bodies: the pair, e.g. ``("panda_hand", "table")``.
        min_distance: smallest distance seen along the whole path [m].
        iterations: advancement steps taken.
    """

    collision_free: bool
    segment: int | None = None
    fraction: float | None = None
    distance: float | None = None
    bodies: tuple[str, str] | None = None
    min_distance: float = float("inf")
    iterations: int = 0

    def to_dict(self) -> dict:
        finite = np.isfinite(self.min_distance)
        return {
            "collision_free": self.collision_free,
            "segment": self.segment,
            "fraction": self.fraction,
            "distance": self.distance,
            "bodies": list(self.bodies) if self.bodies else None,
            "min_distance": float(self.min_distance) if finite else None,
            "iterations": self.iterations,
        }


class CollisionChecker:
    """Signed distances between ``robot`` and ``scene`` (and the robot with itself).

    Args:
        robot: the robot; its links' convex pieces are the collision bodies (robot.collision_links).
        scene: the obstacles; changes to it are picked up at the next call.
        max_distance: default query distance [m] for :meth:`distances` and :meth:`trajectory_distances`.
        self_collision: check link–link pairs (the SRDF's disabled pairs and links whose relative pose
            depends on at most one joint are skipped).

    Example:
        >>> checker = CollisionChecker(robot, scene)
        >>> checker.min_distance(q), checker.in_collision(q), checker.segment_in_collision(q0, q1)
    """

    def __init__(self, robot: Robot, scene: Scene, *, max_distance: float = DEFAULT_MAX_DISTANCE, self_collision: bool = True):
        from armopt.robot import Robot

        if not isinstance(robot, Robot):
            raise InvalidInputError(f"robot must be an armopt.Robot; got {type(robot).__name__}")
        if not isinstance(scene, Scene):
            raise InvalidInputError(f"scene must be an armopt.Scene; got {type(scene).__name__}")
        self.robot = robot
        self.scene = scene
        self.max_distance = positive_float(max_distance, "max_distance", allow_zero=True)
        # The robot's geometry, levers and pairs: the same for every checker on this robot, so
        # computed once (~0.6 ms). Shared, so read-only: nothing below writes into these arrays.
        self.__dict__.update(_robot_static(robot, self_collision))
        # Per checker: the swept hulls are scratch (their points are rewritten per segment), and
        # coal's distance functors keep state between calls.
        self._swept_hulls = []
        self._swept_points = []
        for l in range(self._L):
            hull = coal_convex(np.vstack([self._red_pad[l], self._red_pad[l]]), [(0, 1, 2)])
            hull.setSweptSphereRadius(float(self._link_margin[l]))
            self._swept_hulls.append(hull)
            self._swept_points.append(hull.points())  # a writable view: rewritten per segment
        self._pair_fn: dict = {}  # (id, id) -> (functor, shape, shape): the shapes kept alive with it
        self._req = coal.DistanceRequest()
        self._req.enable_signed_distance = True
        self._res = coal.DistanceResult()
        self._identity = coal.Transform3s()
        self._self_fn = [coal.ComputeDistance(self._link_shapes[a], self._link_shapes[b]) for a, b in self._self_pairs.tolist()]
        self._self_index = {(a, b): k for k, (a, b) in enumerate(self._self_pairs.tolist())}
        self._scene_version = -1
        self._sync_scene()

    # ------------------------------------------------------------------ setup
    @property
    def self_pairs(self) -> list[tuple[str, str]]:
        """The link pairs checked for self-collision."""
        return [(self.link_names[a], self.link_names[b]) for a, b in self._self_pairs]

    @property
    def obstacle_names(self) -> list[str]:
        self._sync_scene()
        return [ob.name for ob in self._obstacles]

    def _sync_scene(self) -> None:
        if self.scene.version == self._scene_version:
            return
        obs: list[Obstacle] = [ob.grown() for ob in self.scene]  # padded obstacles as the robot must clear them
        self._obstacles = obs
        self._ob_shapes = [_coal_shape(ob) for ob in obs]
        # One coal functor per link–obstacle pair (cheaper per call than coal.distance).
        self._ob_fn = [[coal.ComputeDistance(shape, ob) for ob in self._ob_shapes] for shape in self._link_shapes]
        self._ob_tf = [coal.Transform3s(ob.T_world_obstacle[:3, :3].copy(), ob.T_world_obstacle[:3, 3].copy()) for ob in obs]
        O = len(obs)
        self._ob_R = np.array([ob.T_world_obstacle[:3, :3] for ob in obs]).reshape(O, 3, 3)
        self._ob_t = np.array([ob.T_world_obstacle[:3, 3] for ob in obs]).reshape(O, 3)
        self._ob_code = np.array([_SHAPE_CODE[ob.shape] for ob in obs], dtype=np.int64)
        params = np.zeros((O, 4))  # box: half sizes; round shapes: radius, half length; mesh: centre, radius
        for i, ob in enumerate(obs):
            if ob.shape is Shape.BOX:
                params[i, :3] = ob.size / 2.0
            elif ob.shape is Shape.MESH:
                c = (ob.vertices.min(axis=0) + ob.vertices.max(axis=0)) / 2.0
                params[i] = [*c, np.max(np.linalg.norm(ob.vertices - c, axis=1))]
            else:
                params[i, 0] = ob.radius
                params[i, 1] = (ob.length or 0.0) / 2.0
        self._ob_params = params
        self._ob_A = [np.ascontiguousarray(self._ob_R[:, :, i].T) for i in range(3)]  # (3, O) each
        Rt = np.einsum("oji,oj->oi", self._ob_R, self._ob_t)
        self._ob_b = [Rt[:, i] for i in range(3)]
        self._ob_groups = [(c, np.flatnonzero(self._ob_code == c)) for c in range(5) if np.any(self._ob_code == c)]
        self._kernel_obstacles = tuple(np.ascontiguousarray(x) for x in (self._ob_R, self._ob_t, self._ob_code, params))
        self._scene_version = self.scene.version

    # ------------------------------------------------------------------ broad phase
    def _obstacle_sd(self, P: np.ndarray) -> np.ndarray:
        """Signed distance from world points P (..., 3) to every obstacle: (..., O). Exact for
        primitives; for meshes, the distance to their bounding sphere (a lower bound)."""
        O = len(self._obstacles)
        lead = P.shape[:-1]
        if O == 0:
            return np.zeros((*lead, 0))
        X = P.reshape(-1, 3)
        # Local coordinates in every obstacle's frame, one (N, O) array per axis: x_o = R_oᵀ (p − t_o).
        lx, ly, lz = (X @ self._ob_A[i] - self._ob_b[i] for i in range(3))
        out = np.empty((len(X), O))
        for code, idx in self._ob_groups:
            x, y, z = lx[:, idx], ly[:, idx], lz[:, idx]
            prm = self._ob_params[idx]
            if code == 0:  # box
                qx, qy, qz = np.abs(x) - prm[:, 0], np.abs(y) - prm[:, 1], np.abs(z) - prm[:, 2]
                outside = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2 + np.maximum(qz, 0) ** 2)
                out[:, idx] = outside + np.minimum(np.maximum(np.maximum(qx, qy), qz), 0.0)
            elif code == 1:  # sphere
                out[:, idx] = np.sqrt(x * x + y * y + z * z) - prm[:, 0]
            elif code == 2:  # cylinder
                dr = np.sqrt(x * x + y * y) - prm[:, 0]
                dz = np.abs(z) - prm[:, 1]
                out[:, idx] = np.sqrt(np.maximum(dr, 0.0) ** 2 + np.maximum(dz, 0.0) ** 2) + np.minimum(np.maximum(dr, dz), 0.0)
            elif code == 3:  # capsule
                zz = z - np.clip(z, -prm[:, 1], prm[:, 1])
                out[:, idx] = np.sqrt(x * x + y * y + zz * zz) - prm[:, 0]
            else:  # mesh: its bounding sphere
                out[:, idx] = np.sqrt((x - prm[:, 0]) ** 2 + (y - prm[:, 1]) ** 2 + (z - prm[:, 2]) ** 2) - prm[:, 3]
        return out.reshape(*lead, O)

    def _centers(self, T: np.ndarray) -> np.ndarray:
        """World centres (k, L, S, 3) of every link's bounding spheres."""
        return np.matmul(T[..., None, :3, :3], self._sph_c[..., None])[..., 0] + T[..., None, :3, 3]

    def _obstacle_bounds(self, C: np.ndarray, extra: np.ndarray | float = 0.0) -> np.ndarray:
        """Lower bound (k, L, O) of link–obstacle distance from sphere centres C (k, L, S, 3),
        the spheres' radii grown by ``extra`` (k, L, S)."""
        sd = self._obstacle_sd(C) - (self._sph_r + extra)[..., None]
        return sd.min(axis=2)

    def _self_bounds(self, C: np.ndarray) -> np.ndarray:
        a, b = self._self_pairs[:, 0], self._self_pairs[:, 1]
        gap = np.linalg.norm(C[:, a, :, None] - C[:, b, None, :], axis=-1)
        gap -= self._sph_r[a][:, :, None] + self._sph_r[b][:, None, :]
        return gap.min(axis=(-1, -2))

    # ------------------------------------------------------------------ narrow phase
    def _pair(self, shape1, tf1, shape2, tf2) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        # A functor this checker owns, never coal's free function: that one keeps solver state
        # between calls in the process (one penetrating box–box query anywhere changed every later
        # distance in its last bits, and a plan's waypoints by up to mrad), so results would depend
        # on what the process computed before. A checker's own functors see only its own calls.
        key = (id(shape1), id(shape2))
        entry = self._pair_fn.get(key)
        if entry is None:
            entry = self._pair_fn[key] = (coal.ComputeDistance(shape1, shape2), shape1, shape2)
        return self._call(entry[0], tf1, tf2)

    def _self_fn_for(self, a: int, b: int):
        k = self._self_index.get((a, b))
        if k is not None:
            return self._self_fn[k]
        return coal.ComputeDistance(self._link_shapes[a], self._link_shapes[b])

    def _call(self, fn, tf1, tf2) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        res = self._res
        res.clear()
        d = fn(tf1, tf2, self._req, res)
        return d, res.getNearestPoint1(), res.getNearestPoint2(), -res.normal

    def _discrete(self, T: np.ndarray, max_distance: float) -> tuple[Contacts, int]:
        self._sync_scene()
        C = self._centers(T)
        rows: list[tuple] = []
        tfs: dict[tuple[int, int], coal.Transform3s] = {}

        def tf(t: int, l: int) -> coal.Transform3s:
            out = tfs.get((t, l))
            if out is None:
                out = tfs[(t, l)] = coal.Transform3s(T[t, l, :3, :3], T[t, l, :3, 3])
            return out

        lb = self._obstacle_bounds(C)
        hits = np.nonzero(lb <= max_distance)
        calls = len(hits[0])
        ob_fn, ob_tf = self._ob_fn, self._ob_tf
        for t, l, o in zip(*(h.tolist() for h in hits)):
            d, p1, p2, n = self._call(ob_fn[l][o], tf(t, l), ob_tf[o])
            if d <= max_distance:
                rows.append((t, l, o, False, d, p1, p2, n))
        if len(self._self_pairs):
            lbs = self._self_bounds(C)
            hits = np.nonzero(lbs <= max_distance)
            calls += len(hits[0])
            pairs = self._self_pairs.tolist()
            for t, p in zip(*(h.tolist() for h in hits)):
                a, b = pairs[p]
                d, p1, p2, n = self._call(self._self_fn[p], tf(t, a), tf(t, b))
                if d <= max_distance:
                    rows.append((t, a, b, True, d, p1, p2, n))
        return _contacts(rows), calls

    def _swept(self, T: np.ndarray, max_distance: float) -> tuple[SweptContacts, int]:
        self._sync_scene()
        if T.shape[0] < 2 or not self._obstacles:
            return _swept_contacts([]), 0
        C = self._centers(T)
        mid = (C[:-1] + C[1:]) / 2.0
        half = np.linalg.norm(C[1:] - C[:-1], axis=-1) / 2.0
        lb = self._obstacle_bounds(mid, half)
        hits = np.nonzero(lb <= max_distance)
        if len(hits[0]) == 0:
            return _swept_contacts([]), 0
        # Reduced-hull vertices of every link at every waypoint, in the world frame: (T, L, 16, 3).
        W = np.matmul(self._red_pad, T[..., :3, :3].transpose(0, 1, 3, 2)) + T[..., None, :3, 3]
        seg, link, obst, dist, pts, nrm = [], [], [], [], [], []
        r = REDUCED_HULL_VERTICES
        for s, l, o in zip(*(h.tolist() for h in hits)):
            buf = self._swept_points[l]
            buf[:r] = W[s, l]
            buf[r:] = W[s + 1, l]
            d, p, _, n = self._pair(self._swept_hulls[l], self._identity, self._ob_shapes[o], self._ob_tf[o])
            if d <= max_distance:
                seg.append(s)
                link.append(l)
                obst.append(o)
                dist.append(d)
                pts.append(p)
                nrm.append(n)
        if not seg:
            return _swept_contacts([]), len(hits[0])
        s_, l_ = np.array(seg), np.array(link)
        p, n = np.array(pts), np.array(nrm)
        # Support points of the full hull towards the obstacle (along -n) at both waypoints.
        ends = []
        for k in (0, 1):
            Tk = T[s_ + k, l_]
            Rk = Tk[:, :3, :3]
            local_dir = np.matmul(n[:, None, :], Rk)  # (m, 1, 3) = (Rᵀ n)ᵀ
            V = self._vert_pad[l_]
            best = np.argmin(np.matmul(V, local_dir.transpose(0, 2, 1))[..., 0], axis=1)
            ends.append(np.matmul(Rk, V[np.arange(len(best)), best][..., None])[..., 0] + Tk[:, :3, 3])
        p0, p1 = ends
        a = np.linalg.norm(p1 - p, axis=1)
        b = np.linalg.norm(p0 - p, axis=1)
        alpha = np.where(a + b > 1e-12, a / np.maximum(a + b, 1e-12), 0.5)
        return SweptContacts(s_, l_, np.array(obst), np.array(dist), p, n, p0, p1, alpha), len(hits[0])

    # ------------------------------------------------------------------ public queries
    def distances(self, q: object, max_distance: float | None = None) -> Contacts:
        """Every robot–obstacle and robot–robot pair closer than ``max_distance`` [m] at ``q`` (n,),
        between convex bodies (a link's pieces contain its mesh: their distance is a lower bound on
        the mesh's, see :meth:`exact_clearance`)."""
        Q = self._configs(q, single=True)
        md = self.max_distance if max_distance is None else positive_float(max_distance, "max_distance", allow_zero=True)
        return self._discrete(self.robot.link_poses(Q), md)[0]

    def min_distance(self, q: object) -> float:
        """Smallest signed distance [m] at ``q`` over all checked pairs of convex bodies (``inf`` with
        nothing to check); a lower bound on the exact meshes' distance."""
        Q = self._configs(q, single=True)
        self._sync_scene()
        T = self.robot.link_poses(Q)
        C = self._centers(T)
        bounds = [self._obstacle_bounds(C)[0].ravel()]
        if len(self._self_pairs):
            bounds.append(self._self_bounds(C)[0])
        lb = np.concatenate(bounds)
        if lb.size == 0:
            return float("inf")
        O = len(self._obstacles)
        best = float("inf")
        for idx in np.argsort(lb):
            if lb[idx] >= best:
                break  # branch and bound: no remaining pair can be closer
            if idx < self._L * O:
                l, o = divmod(int(idx), O)
                tf = coal.Transform3s(T[0, l, :3, :3], T[0, l, :3, 3])
                d = self._call(self._ob_fn[l][o], tf, self._ob_tf[o])[0]
            else:
                k = int(idx) - self._L * O
                a, b = self._self_pairs[k]
                tfa = coal.Transform3s(T[0, a, :3, :3], T[0, a, :3, 3])
                tfb = coal.Transform3s(T[0, b, :3, :3], T[0, b, :3, 3])
                d = self._call(self._self_fn[k], tfa, tfb)[0]
            best = min(best, d)
        return float(best)

    def in_collision(self, q: object, *, tolerance: float = CONTACT_TOLERANCE) -> bool:
        """True if any checked pair at ``q`` is closer than ``tolerance`` [m] (touching or
        penetrating with ``tolerance=0``): a contact of the convex pieces confirmed on the exact
        geometry (:meth:`exact_clearance`)."""
        Q = self._configs(q, single=True)
        tol = positive_float(tolerance, "tolerance", allow_zero=True)
        T = self.robot.link_poses(Q)
        contacts = self._discrete(T, tol)[0]
        seen = set()
        for l, o, s, d in zip(contacts.link.tolist(), contacts.other.tolist(), contacts.other_is_link.tolist(), contacts.distance):
            key = (self.link_names[l], self.link_names[o] if s else o, s)
            if d > tol or key in seen:
                continue
            seen.add(key)
            if self._exact(T[0], l, o, s, tol, distance=False) <= tol:
                return True
        return False

    def exact_clearance(self, q: object, link: str, other: str, margin: float = 0.0) -> float:
        """Clearance [m] between ``link`` and ``other`` (an obstacle, or a link) on the exact
        geometry at ``q``: 0.0 when they are closer than ``margin`` [m] (surfaces within the margin,
        or one wholly inside the other), else their exact surface distance (> margin)."""
        Q = self._configs(q, single=True)
        T = self.robot.link_poses(Q)[0]
        try:
            l = self.link_names.index(link)
        except ValueError:
            raise InvalidInputError(f"no collision link {link!r}; the links are {sorted(set(self.link_names))}") from None
        names = self.obstacle_names
        if other in names:
            return self._exact(T, l, names.index(other), False, margin)
        if other in self.link_names:
            return self._exact(T, l, self.link_names.index(other), True, margin)
        raise InvalidInputError(f"{other!r} is neither an obstacle ({names}) nor a collision link")

    def _exact(self, T: np.ndarray, l: int, o: int, other_is_link: bool, margin: float, distance: bool = True) -> float:
        """Exact clearance (see :meth:`exact_clearance`) of body l's link and obstacle o, or body o's
        link, with link poses T (L, 4, 4). A body without exact geometry answers with its piece.
        With ``distance=False`` a free pair answers just above ``margin`` (a yes/no query)."""
        ex = self._body_exact[l]
        ex_o = self._body_exact[o] if other_is_link else None
        if ex is None or (other_is_link and ex_o is None):
            if other_is_link:
                return self._call(self._self_fn_for(l, o), _tf(T[l]), _tf(T[o]))[0]
            return self._call(self._ob_fn[l][o], _tf(T[l]), self._ob_tf[o])[0]
        if other_is_link:
            others = [(shape, T[o] @ T_le) for shape, T_le in ex_o.shapes()]
        else:
            ob = self._obstacles[o]
            others = [(self._ob_shapes[o], ob.T_world_obstacle)]
        shapes = [(shape, T[l] @ T_le) for shape, T_le in ex.shapes()]
        if surfaces_within(shapes, others, margin):
            return 0.0
        # No surface contact: still a collision if one body lies wholly inside the other.
        if other_is_link:
            inside = ex.contains_point(_inv_apply(T[l], _apply(T[o], ex_o.reference_point()))) or ex_o.contains_point(
                _inv_apply(T[o], _apply(T[l], ex.reference_point()))
            )
        else:
            inside = ex.contains_point(_inv_apply(T[l], _reference_point(ob)))
        if inside:
            return 0.0
        free = float(np.nextafter(margin, np.inf))
        return max(surface_distance(shapes, others), free) if distance else free

    def trajectory_distances(
        self, Q: object, max_distance: float | None = None, *, swept: bool = True, substeps: int = 1
    ) -> TrajectoryDistances:
        """Discrete distances at every waypoint and swept-hull distances over every segment of Q (T, n).

        This is the call the optimizer makes each iteration: one FK for the whole trajectory, a
        vectorized broad phase, and coal only for the pairs within ``max_distance`` [m].
        ``substeps=k`` sweeps k hulls per segment, between its configurations at u = i/k: the hull of
        two poses misses the arc a rotating link bulges out by, and halving a segment quarters it.
        """
        Qa = self._configs(Q, single=False)
        md = self.max_distance if max_distance is None else positive_float(max_distance, "max_distance", allow_zero=True)
        if not isinstance(substeps, int) or substeps < 1:
            raise InvalidInputError(f"substeps must be a positive integer; got {substeps!r}")
        k = substeps if swept else 1
        T_all = self.robot.link_poses(substep_configurations(Qa, k))  # every waypoint is every k-th pose
        disc, n1 = self._discrete(T_all[::k], md)
        if not swept:
            sw, n2 = _swept_contacts([]), 0
        else:
            sw, n2 = self._swept(T_all, md)
            if k > 1:  # sub-segment h is part h mod k of segment h // k
                seg, sub = np.divmod(sw.segment, k)
                sw = replace(sw, segment=seg, u0=sub / k, u1=(sub + 1) / k)
        min_wp = np.full(len(Qa), np.inf)
        np.minimum.at(min_wp, disc.waypoint, disc.distance)
        min_seg = np.full(max(len(Qa) - 1, 0), np.inf)
        np.minimum.at(min_seg, sw.segment, sw.distance)
        return TrajectoryDistances(disc, sw, min_wp, min_seg, n1 + n2)

    def check_path(self, Q: object, *, tolerance: float = CONTACT_TOLERANCE, max_iterations: int = 5000) -> PathCheck:
        """Exact continuous collision check of the joint-space polyline through Q (T, n).

        Conservative advancement on every segment at once: at a configuration where a link's
        clearance is d, no point of it can reach an obstacle before the joints have moved far enough
        for the fastest point of the link to travel d, so the segment parameter advances by
        d / (Σⱼ |Δqⱼ| · leverⱼ). Clearance below ``tolerance`` [m] counts as a collision; so does a
        segment still undecided after ``max_iterations`` steps (never a false "free").
        """
        Qa = self._configs(Q, single=False)
        tol = positive_float(tolerance, "tolerance")
        if len(Qa) == 1:
            Qa = np.vstack([Qa, Qa])
        q0, dq = Qa[:-1], np.diff(Qa, axis=0)
        return self._advance(lambda idx, u: q0[idx] + u[:, None] * dq[idx], np.abs(dq), tol, max_iterations)

    def check_trajectory(self, trajectory, *, tolerance: float = CONTACT_TOLERANCE, max_iterations: int = 5000) -> PathCheck:
        """Exact continuous collision check of a timed trajectory (what the robot executes).

        Each polynomial piece is advanced like a segment, with the piece's exact peak joint
        velocities × its duration bounding how far each joint can move per unit of the piece's
        parameter. ``segment`` and ``fraction`` in the result refer to the trajectory's pieces.
        """
        from armopt.timing import TimedTrajectory

        if not isinstance(trajectory, TimedTrajectory):
            raise InvalidInputError(f"trajectory must be an armopt.TimedTrajectory; got {type(trajectory).__name__}")
        tol = positive_float(tolerance, "tolerance")
        c, t0 = trajectory.coefficients, trajectory.breaks[:-1]
        h = np.diff(trajectory.breaks)
        piece = TimedTrajectory(np.array([0.0, 1.0]), c[:1])  # scratch for per-piece peaks
        speed = np.empty((len(h), trajectory.n_joints))
        for k in range(len(h)):
            piece.breaks[1] = h[k]
            piece.coefficients = c[k : k + 1]
            speed[k] = piece.peak_velocity() * h[k]
        return self._advance(lambda idx, u: trajectory.sample(t0[idx] + u * h[idx])[0], speed, tol, max_iterations)

    def _advance(self, configs, joint_speed: np.ndarray, tol: float, max_iterations: int) -> PathCheck:
        """Conservative advancement over S pieces at once. ``configs(idx, u)`` gives the
        configurations of pieces ``idx`` at parameters ``u`` in [0, 1]; ``joint_speed`` (S, n)
        bounds |dq/du| per piece and joint.

        Motion bound: over a parameter interval δ, a point of link l moves at most
        Σⱼ sⱼ δ Rⱼ, with Rⱼ the largest distance of the link from joint j's axis during the interval.
        Rⱼ is at most the configuration-independent lever, and at most its value at the probe
        (from the link's bounding spheres) plus how far the joints after j can carry the link,
        δ Σᵢ sᵢ leverᵢ. Both bounds hold in either direction, so a probe at u with clearance d
        clears [u − δ, u + δ] where the bound reaches d. Probes are placed ahead of the cleared
        prefix by a fraction of the last radius; when a probe's interval does not reach back to
        the prefix (clearance fell), the next probe is at the prefix's end (the classic step).
        A contact (clearance ≤ tol) at a probe at the prefix's end is reported at once: the first one
        on its piece. One at a look-ahead probe is kept, and reported when the prefix reaches it
        without touching first; so a motion where any probe saw a contact is never called free.
        """
        self._sync_scene()
        S = len(joint_speed)
        speed_obs = joint_speed @ self._motion_lever.T  # (S, L): bound on link point speed per unit u
        speed_self = joint_speed @ self._self_lever.T  # (S, P)
        covered = np.zeros(S)  # [0, covered) of every piece is known to be free
        probe = np.zeros(S)
        pending_u, pending = np.full(S, np.inf), {}  # per piece: its earliest look-ahead contact
        active = np.ones(S, dtype=bool)
        min_seen = np.inf
        O = len(self._obstacles)
        for it in range(1, max_iterations + 1):
            idx = np.flatnonzero(active)
            u = probe[idx]
            T, d_obs, d_self, A1, B2 = self._probe(configs(idx, u), joint_speed[idx])
            for a, l, o in zip(*(h.tolist() for h in np.nonzero(d_obs <= 0.05))):
                tf = coal.Transform3s(T[a, l, :3, :3], T[a, l, :3, 3])
                d_obs[a, l, o] = self._call(self._ob_fn[l][o], tf, self._ob_tf[o])[0]
            for a, p in zip(*(h.tolist() for h in np.nonzero(d_self <= 0.05))):
                i, j = self._self_pairs[p].tolist()
                tfa = coal.Transform3s(T[a, i, :3, :3], T[a, i, :3, 3])
                tfb = coal.Transform3s(T[a, j, :3, :3], T[a, j, :3, 3])
                d_self[a, p] = self._call(self._self_fn[p], tfa, tfb)[0]
            self._confirm(T, d_obs, d_self, tol)
            link_clear = d_obs.min(axis=2) if O else np.full((len(idx), self._L), np.inf)
            clear = np.concatenate([link_clear, d_self], axis=1)  # (A, L + P)
            if clear.size:
                min_seen = min(min_seen, float(clear.min()))
            at_front = u <= covered[idx]
            hit = clear.min(axis=1, initial=np.inf) <= tol
            if np.any(hit & at_front):
                row = int(np.flatnonzero(hit & at_front)[np.argmin(idx[hit & at_front])])
                return self._contact(int(idx[row]), float(u[row]), clear[row], d_obs[row], min_seen, it)
            for row in np.flatnonzero(hit).tolist():  # look-ahead contacts: kept until the prefix gets there
                s = int(idx[row])
                if u[row] < pending_u[s]:
                    pending_u[s], pending[s] = u[row], self._contact(s, float(u[row]), clear[row], d_obs[row], min_seen, it)
            # Radius δ each probe clears: per link the larger of the two bounds' solutions.
            dl = np.maximum(link_clear, 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                r_lever = np.where(speed_obs[idx] > 0, dl / speed_obs[idx], np.inf)
                disc = np.sqrt(A1 * A1 + 2.0 * B2 * dl)  # root of A1 δ + B2 δ² / 2 = d
                # Nothing to hit (no obstacle, no self pair): d = inf clears everything (inf/inf is NaN).
                r_local = np.where((A1 + disc > 0) & np.isfinite(dl), 2.0 * dl / (A1 + disc), np.inf)
                r_self = np.where(speed_self[idx] > 0, np.maximum(d_self, 0.0) / speed_self[idx], np.inf)
            radius = np.minimum(np.maximum(r_lever, r_local).min(axis=1, initial=np.inf), r_self.min(axis=1, initial=np.inf))
            radius[hit] = 0.0  # a look-ahead probe in contact: advance from the prefix instead
            reaches = u - radius <= covered[idx]
            cov = np.where(reaches, np.maximum(covered[idx], u + radius), covered[idx])
            covered[idx] = cov
            # The prefix passed a look-ahead contact without touching first: that contact is the first.
            reached = idx[np.isfinite(pending_u[idx]) & (covered[idx] >= pending_u[idx])]
            if len(reached):
                return replace(pending[int(reached.min())], min_distance=min_seen, iterations=it)
            probe[idx] = np.minimum(np.where(reaches, cov + _LOOK_AHEAD * radius, cov), 1.0)
            active[idx[cov >= 1.0]] = False
            if not active.any():
                return PathCheck(True, min_distance=min_seen, iterations=it)
        s = int(np.flatnonzero(active)[0])
        return PathCheck(False, s, float(covered[s]), None, None, min_seen, max_iterations)

    def _confirm(self, T: np.ndarray, d_obs: np.ndarray, d_self: np.ndarray, tol: float) -> None:
        """Where a piece is within ``tol`` of an obstacle or another link, replace its clearance by
        the exact one of its link (in place): the pieces contain the mesh, so a mesh point in a piece
        is at least the link's exact clearance away, and the motion bounds of the piece still hold."""
        memo: dict[tuple, float] = {}
        names = self.link_names
        for a, l, o in zip(*(h.tolist() for h in np.nonzero(d_obs <= tol))):
            key = (a, names[l], o, False)
            if key not in memo:
                memo[key] = self._exact(T[a], l, o, False, tol)
            d_obs[a, l, o] = max(d_obs[a, l, o], memo[key]) if memo[key] > tol else min(d_obs[a, l, o], memo[key])
        for a, p in zip(*(h.tolist() for h in np.nonzero(d_self <= tol))):
            i, j = self._self_pairs[p].tolist()
            key = (a, *sorted((names[i], names[j])), True)
            if key not in memo:
                memo[key] = self._exact(T[a], i, j, True, tol)
            d_self[a, p] = max(d_self[a, p], memo[key]) if memo[key] > tol else min(d_self[a, p], memo[key])

    def _probe(self, Q: np.ndarray, joint_speed: np.ndarray):
        """Link poses T (A, L, 4, 4), sphere lower bounds of the obstacle (A, L, O) and self-pair
        (A, P) distances, and the motion coefficients (lin, quad), each (A, L), at configurations Q
        (A, n): while the joints move at most joint_speed × δ from a probe, no point of link l moves
        more than lin δ + quad δ² / 2. One compiled pass; tests hold it to numpy references
        (:meth:`_centers`, :meth:`_obstacle_bounds`, :meth:`_self_bounds`, and one of the motion
        coefficients)."""
        A = len(Q)
        T = np.empty((A, self._L, 4, 4))
        d_obs = np.empty((A, self._L, len(self._obstacles)))
        d_self = np.empty((A, len(self._self_pairs)))
        lin, quad = np.empty((A, self._L)), np.empty((A, self._L))
        kernels.probe_bounds(
            np.ascontiguousarray(Q, dtype=float),
            np.ascontiguousarray(joint_speed, dtype=float),
            *self._kernel_links,
            *self._kernel_obstacles,
            *self._kernel_motion,
            T,
            d_obs,
            d_self,
            lin,
            quad,
        )
        return T, d_obs, d_self, lin, quad

    def _contact(self, piece: int, u: float, clear: np.ndarray, d_obs: np.ndarray, min_seen: float, it: int) -> PathCheck:
        """The verdict for a contact found at parameter u of ``piece`` (clear: (L + P,) clearances of
        its links and self pairs there; d_obs: (L, O) its link–obstacle distances)."""
        col = int(np.argmin(clear))
        if col < self._L:
            body = (self.link_names[col], self._obstacles[int(np.argmin(d_obs[col]))].name)
        else:
            a, b = self._self_pairs[col - self._L]
            body = (self.link_names[a], self.link_names[b])
        return PathCheck(False, piece, u, float(clear[col]), body, min_seen, it)

    def segment_in_collision(self, q0: object, q1: object, *, tolerance: float = CONTACT_TOLERANCE) -> bool:
        """True if any configuration on the straight joint-space segment q0 → q1 collides (exact, continuous)."""
        a = self._configs(q0, single=True)
        b = self._configs(q1, single=True)
        return not self.check_path(np.vstack([a, b]), tolerance=tolerance).collision_free

    def path_in_collision(self, Q: object, *, tolerance: float = CONTACT_TOLERANCE) -> bool:
        """True if the polyline through Q (T, n) collides anywhere (see :meth:`check_path`)."""
        return not self.check_path(Q, tolerance=tolerance).collision_free

    def _configs(self, q: object, *, single: bool) -> np.ndarray:
        arr = self.robot.check_configuration(q)
        if single:
            if arr.ndim != 1:
                raise InvalidInputError(f"q must be one configuration of shape ({self.robot.n},); got shape {arr.shape}")
            return arr[None]
        if arr.ndim != 2 or len(arr) < 1:
            raise InvalidInputError(f"Q must be a trajectory of shape (T, {self.robot.n}); got shape {arr.shape}")
        return arr


def _tf(T: np.ndarray) -> coal.Transform3s:
    return coal.Transform3s(T[:3, :3], T[:3, 3])


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (in the frame) in the world, with T = T_world_frame."""
    return T[:3, :3] @ p + T[:3, 3]


def _inv_apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (world) in the frame T_world_frame."""
    return T[:3, :3].T @ (p - T[:3, 3])


def _reference_point(ob: Obstacle) -> np.ndarray:
    """A point of the obstacle (world frame) [m]: its centre, or a mesh obstacle's first vertex."""
    T = ob.T_world_obstacle
    if ob.shape is Shape.MESH:
        return T[:3, :3] @ ob.vertices[0] + T[:3, 3]
    return T[:3, 3].copy()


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


_ONE_TRIANGLE = coal.StdVec_Triangle()
_ONE_TRIANGLE.append(coal.Triangle(0, 1, 2))


def _coal_shape(ob: Obstacle):
    if ob.shape is Shape.BOX:
        return coal_box(ob.size)
    if ob.shape is Shape.SPHERE:
        return coal.Sphere(ob.radius)
    if ob.shape is Shape.CYLINDER:
        return coal.Cylinder(ob.radius, ob.length)
    if ob.shape is Shape.CAPSULE:
        return coal.Capsule(ob.radius, ob.length)
    return coal_convex(ob.vertices, ob.faces)


def _contacts(rows: list[tuple]) -> Contacts:
    m = len(rows)
    if m == 0:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, dtype=np.int64)
        return Contacts(zi, zi, zi, np.zeros(0, bool), np.zeros(0), z3, z3, z3)
    t, l, o, s, d, p1, p2, n = zip(*rows)
    return Contacts(np.array(t), np.array(l), np.array(o), np.array(s), np.array(d), np.array(p1), np.array(p2), np.array(n))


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


_STATIC: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Robot -> (key, arrays)


def _robot_static(robot: Robot, self_collision: bool) -> dict:
    """A checker's robot-only data (attribute name -> value), cached per robot; recomputed if the
    limits, the disabled pairs or the collision bodies (``robot.collision_links``, replaced as a
    list; the cache holds it, so its id is not reused) it depends on have changed."""
    key = (
        self_collision,
        robot.lower.tobytes(),
        robot.upper.tobytes(),
        frozenset(robot.disabled_collision_pairs),
        id(robot.collision_links),
    )
    cached = _STATIC.get(robot)
    if cached is None or cached[0] != key:
        cached = _STATIC[robot] = (key, _compute_robot_static(robot, self_collision))
    return cached[1]


def _compute_robot_static(robot: Robot, self_collision: bool) -> dict:
    links = robot.collision_links
    chain = robot.chain
    d: dict = {"link_names": [c.link for c in links], "_L": len(links)}
    d["_body_exact"] = [getattr(c, "exact", None) for c in links]
    d["_collision_links"] = links  # keeps the list alive: its id is part of the cache key
    d["_link_shapes"] = [c.geometry.coal_convex() for c in links]
    d["_link_vertices"] = [c.geometry.vertices for c in links]
    d["_link_margin"] = np.array([c.geometry.reduced_margin for c in links])
    d["_sph_c"] = np.array([c.geometry.sphere_centers for c in links]).reshape(-1, SLAB_SPHERES, 3)
    d["_sph_r"] = np.array([c.geometry.sphere_radii for c in links]).reshape(-1, SLAB_SPHERES)
    m = max((len(v) for v in d["_link_vertices"]), default=1)
    d["_vert_pad"] = np.array([np.vstack([v, np.repeat(v[:1], m - len(v), axis=0)]) for v in d["_link_vertices"]]).reshape(-1, m, 3)
    r = REDUCED_HULL_VERTICES
    d["_red_pad"] = np.array(
        [np.vstack([v, np.repeat(v[:1], r - len(v), axis=0)]) for v in (c.geometry.reduced_vertices for c in links)]
    ).reshape(-1, r, 3)
    d["_link_frames"] = np.array([c.frame_id for c in links], dtype=np.int64)
    d["_link_joint"] = np.array([c.joint for c in links], dtype=np.int64)
    d["_motion_lever"] = _motion_levers(robot, d)
    d["_strict_ancestors"] = (chain.ancestors & ~np.eye(chain.n, dtype=bool)).astype(float)  # [i, j]: j before i
    d["_revolute"] = chain.kernel_arrays[7]
    d["_link_ancestors"] = np.array(
        [chain.ancestors[j] if j >= 0 else np.zeros(chain.n, bool) for j in d["_link_joint"]], dtype=float
    ).reshape(-1, chain.n)
    d["_self_pairs"], d["_self_lever"] = (
        _self_collision_pairs(robot, d) if self_collision else (np.zeros((0, 2), np.int64), np.zeros((0, robot.n)))
    )
    # The same data as contiguous arrays for the compiled probe geometry (armopt.kernels.probe_bounds).
    d["_kernel_links"] = (
        chain.kernel_arrays,
        np.ascontiguousarray(chain.frame_joint[d["_link_frames"]], dtype=np.int64),
        np.ascontiguousarray(chain.frame_placement[d["_link_frames"]]),
        np.ascontiguousarray(d["_sph_c"]),
        np.ascontiguousarray(d["_sph_r"]),
    )
    d["_kernel_motion"] = (
        np.ascontiguousarray(d["_self_pairs"], dtype=np.int64),
        d["_revolute"],
        np.ascontiguousarray(d["_link_ancestors"]),
        np.ascontiguousarray(d["_motion_lever"]),
        np.ascontiguousarray(d["_strict_ancestors"]),
    )
    return d


def _motion_levers(robot: Robot, d: dict) -> np.ndarray:
    """lever[l, j] ≥ speed of any point of link l per unit motion of joint j [m/rad or m/m]."""
    chain = robot.chain
    lever = np.zeros((d["_L"], chain.n))
    trans = [np.linalg.norm(jt.placement[:3, 3]) for jt in chain.joints]
    slide = [0.0 if jt.revolute else max(abs(lo), abs(hi)) for jt, lo, hi in zip(chain.joints, robot.lower, robot.upper)]
    for l in range(d["_L"]):
        k = d["_link_joint"][l]
        if k < 0:
            continue
        P = chain.frame_placement[d["_link_frames"][l]]
        local = d["_link_vertices"][l] @ P[:3, :3].T + P[:3, 3]
        reach = float(np.max(np.linalg.norm(local, axis=1)))
        anc = np.flatnonzero(chain.ancestors[k])
        for j in anc:
            if not chain.joints[j].revolute:
                lever[l, j] = 1.0
                continue
            below = [i for i in anc if i > j]
            lever[l, j] = reach + sum(trans[i] + slide[i] for i in below)
    return lever * (1.0 + 1e-9)


def _self_collision_pairs(robot: Robot, d: dict) -> tuple[np.ndarray, np.ndarray]:
    chain = robot.chain
    disabled = robot.disabled_collision_pairs
    names, joint, lever_of = d["link_names"], d["_link_joint"], d["_motion_lever"]
    held = {a.name for a in getattr(robot, "attached", ())}  # attached objects: every pair but their touch links
    pairs, levers = [], []
    for a in range(d["_L"]):
        for b in range(a + 1, d["_L"]):
            if names[a] == names[b] or tuple(sorted((names[a], names[b]))) in disabled:
                continue  # pieces of one link, or a pair the SRDF disables
            ja, jb = joint[a], joint[b]
            anc_a = chain.ancestors[ja] if ja >= 0 else np.zeros(chain.n, bool)
            anc_b = chain.ancestors[jb] if jb >= 0 else np.zeros(chain.n, bool)
            only_a, only_b = anc_a & ~anc_b, anc_b & ~anc_a
            if only_a.sum() + only_b.sum() <= 1 and names[a] not in held and names[b] not in held:
                continue  # rigidly attached or adjacent: their relative pose hardly changes
            pairs.append((a, b))
            levers.append(np.where(only_a, lever_of[a], 0.0) + np.where(only_b, lever_of[b], 0.0))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2), np.array(levers).reshape(-1, chain.n)

"""A robot's collision model: everything the checker needs about the robot, typed and built once.

:func:`collision_model` turns a robot's collision bodies (:func:`armopt.collision.robot_geometry.collision_bodies`)
into a frozen :class:`CollisionModel` — coal shapes, bounding spheres, padded hull vertices, motion
levers, the self-collision pairs — cached per robot and shared by every checker on it (read-only:
nothing writes into its arrays). It is rebuilt when what it depends on changes (the limits, the
disabled pairs, the bodies).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from armopt.collision.geometry import REDUCED_HULL_VERTICES, SLAB_SPHERES
from armopt.collision.robot_geometry import ExactGeometry, LinkCollision, collision_bodies
from armopt.kernels.collision import LinkArrays, MotionArrays, SphereTree

if TYPE_CHECKING:
    from armopt.robot import Robot


@dataclass(frozen=True, eq=False)
class CollisionModel:
    """The collision bodies of one robot (L bodies: a link's convex pieces, attached objects) as arrays.

    Attributes:
        bodies: the :class:`LinkCollision` bodies, in order. link_names: (L) each body's link name.
        exact: (L) each body's exact geometry (None: its piece is exact enough).
        shapes: (L) coal convex shapes of the pieces (link frame).
        vertices: (L) each piece's hull vertices (V_l, 3) [m]; vertices_flat: all of them (ΣV_l, 3),
            body l's at vertex_offsets[l]:vertex_offsets[l + 1].
        reduced_padded: (L, REDUCED_HULL_VERTICES, 3) the reduced hulls' vertices (the swept hulls').
        reduced_margin: (L,) how far each reduced hull must be rounded to contain its piece [m].
        sphere_centers: (L, S, 3) [m] and sphere_radii: (L, S): spheres containing each piece.
        frames: (L,) pinocchio frame ids; joints: (L,) the group joint each body rides on (−1: none).
        motion_lever: (L, n) speed bound of any point of body l per unit motion of joint j [m/rad, m/m].
        self_pairs: (P, 2) body pairs checked for self-collision; self_lever: (P, n) their relative
            speed bound per unit joint motion.
        pair_list: ``self_pairs`` as a list of (a, b) tuples.
        links: the bodies as :class:`~armopt.kernels.collision.LinkArrays` for the compiled kernels;
            motion: the motion bounds as :class:`~armopt.kernels.collision.MotionArrays`;
            tree: the bodies' and links' enclosing spheres (:class:`~armopt.kernels.collision.SphereTree`).
    """

    bodies: tuple[LinkCollision, ...]
    link_names: list[str]
    exact: list[ExactGeometry | None]
    shapes: list
    vertices: list[np.ndarray]
    vertices_flat: np.ndarray
    vertex_offsets: np.ndarray
    reduced_padded: np.ndarray
    reduced_margin: np.ndarray
    sphere_centers: np.ndarray
    sphere_radii: np.ndarray
    frames: np.ndarray
    joints: np.ndarray
    motion_lever: np.ndarray
    self_pairs: np.ndarray
    self_lever: np.ndarray
    pair_list: list[tuple[int, int]]
    links: LinkArrays
    motion: MotionArrays
    tree: SphereTree

    @property
    def n_bodies(self) -> int:
        return len(self.bodies)

    def link_poses(self, robot: Robot, Q: np.ndarray) -> np.ndarray:
        """World poses (k, L, 4, 4) of the bodies at configurations Q (k, n) of ``robot``."""
        return robot.chain.frame_poses(Q, self.frames)


_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Robot -> {self_collision: (key, model)}


def collision_model(robot: Robot, self_collision: bool = True) -> CollisionModel:
    """The robot's :class:`CollisionModel` (with or without self-collision pairs), cached per robot;
    rebuilt if the limits, the disabled pairs or the collision bodies have changed."""
    bodies = collision_bodies(robot)
    key = (robot.lower.tobytes(), robot.upper.tobytes(), frozenset(robot.disabled_collision_pairs), id(bodies))
    per_robot = _MODELS.setdefault(robot, {})
    cached = per_robot.get(self_collision)
    if cached is None or cached[0] != key or cached[1].bodies is not bodies:
        cached = per_robot[self_collision] = (key, _build(robot, bodies, self_collision))
    return cached[1]


def _padded(arrays: list[np.ndarray], m: int) -> np.ndarray:
    return np.array([np.vstack([v, np.repeat(v[:1], m - len(v), axis=0)]) for v in arrays]).reshape(-1, m, 3)


def _build(robot: Robot, bodies: tuple[LinkCollision, ...], self_collision: bool) -> CollisionModel:
    chain = robot.chain
    L = len(bodies)
    vertices = [c.geometry.vertices for c in bodies]
    frames = np.array([c.frame_id for c in bodies], dtype=np.int64)
    joints = np.array([c.joint for c in bodies], dtype=np.int64)
    sph_c = np.ascontiguousarray(np.array([c.geometry.sphere_centers for c in bodies]).reshape(-1, SLAB_SPHERES, 3))
    sph_r = np.ascontiguousarray(np.array([c.geometry.sphere_radii for c in bodies]).reshape(-1, SLAB_SPHERES))
    lever = _motion_levers(robot, frames, joints, vertices)
    names = [c.link for c in bodies]
    if self_collision:
        pairs, self_lever = _self_collision_pairs(robot, names, joints, lever)
    else:
        pairs, self_lever = np.zeros((0, 2), np.int64), np.zeros((0, robot.n))
    link_ancestors = np.array([chain.ancestors[j] if j >= 0 else np.zeros(chain.n, bool) for j in joints], dtype=float).reshape(-1, chain.n)
    strict = (chain.ancestors & ~np.eye(chain.n, dtype=bool)).astype(float)  # [i, j]: j before i
    links = LinkArrays(
        chain.kernel_arrays,
        np.ascontiguousarray(chain.frame_joint[frames], dtype=np.int64),
        np.ascontiguousarray(chain.frame_placement[frames]),
        sph_c,
        sph_r,
    )
    motion = MotionArrays(
        np.ascontiguousarray(pairs, dtype=np.int64), np.ascontiguousarray(link_ancestors), np.ascontiguousarray(lever), strict
    )
    return CollisionModel(
        bodies=bodies,
        link_names=names,
        exact=[c.exact for c in bodies],
        shapes=[c.geometry.coal_convex() for c in bodies],
        vertices=vertices,
        vertices_flat=np.ascontiguousarray(np.vstack(vertices) if vertices else np.zeros((0, 3))),
        vertex_offsets=np.r_[0, np.cumsum([len(v) for v in vertices])].astype(np.int64),
        reduced_padded=_padded([c.geometry.reduced_vertices for c in bodies], REDUCED_HULL_VERTICES),
        reduced_margin=np.array([c.geometry.reduced_margin for c in bodies]).reshape(L),
        sphere_centers=sph_c,
        sphere_radii=sph_r,
        frames=frames,
        joints=joints,
        motion_lever=lever,
        self_pairs=motion.self_pairs,
        self_lever=self_lever,
        pair_list=[(int(a), int(b)) for a, b in motion.self_pairs],
        links=links,
        motion=motion,
        tree=_sphere_tree(bodies, sph_c, sph_r, motion.self_pairs),
    )


def _enclosing(centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(4,): a sphere (centre, radius) containing every sphere (centres (k, 3), radii (k,)):
    about the middle of their bounding box, with a hair of slack over rounding."""
    c = (np.min(centres - radii[:, None], axis=0) + np.max(centres + radii[:, None], axis=0)) / 2.0
    r = float(np.max(np.linalg.norm(centres - c, axis=1) + radii))
    return np.array([*c, r * (1.0 + 1e-12) + 1e-12])


def _sphere_tree(bodies: tuple[LinkCollision, ...], sph_c: np.ndarray, sph_r: np.ndarray, pairs: np.ndarray) -> SphereTree:
    L = len(bodies)
    body = np.array([_enclosing(sph_c[l], sph_r[l]) for l in range(L)]).reshape(L, 4)
    groups: dict[tuple[str, int], list[int]] = {}
    for l, c in enumerate(bodies):  # a link's pieces share its frame
        groups.setdefault((c.link, c.frame_id), []).append(l)
    link = np.empty((L, 4))
    group_of = np.empty(L, dtype=np.int64)
    for g, members in enumerate(groups.values()):
        link[members] = _enclosing(sph_c[members].reshape(-1, 3), sph_r[members].ravel())
        group_of[members] = g
    key = group_of[pairs[:, 0]] * max(len(groups), 1) + group_of[pairs[:, 1]] if len(pairs) else np.zeros(0, np.int64)
    order = np.argsort(key, kind="stable").astype(np.int64)
    sorted_key = key[order]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]]) if len(pairs) else np.zeros(0, np.int64)
    offsets = np.r_[starts, len(pairs)].astype(np.int64)
    return SphereTree(np.ascontiguousarray(body), np.ascontiguousarray(link), pairs, order, offsets)


def _motion_levers(robot: Robot, frames: np.ndarray, joints: np.ndarray, vertices: list[np.ndarray]) -> np.ndarray:
    """lever[l, j] ≥ speed of any point of body l per unit motion of joint j [m/rad or m/m]."""
    chain = robot.chain
    lever = np.zeros((len(frames), chain.n))
    trans = [np.linalg.norm(jt.placement[:3, 3]) for jt in chain.joints]
    slide = [0.0 if jt.revolute else max(abs(lo), abs(hi)) for jt, lo, hi in zip(chain.joints, robot.lower, robot.upper)]
    for l in range(len(frames)):
        k = joints[l]
        if k < 0:
            continue
        P = chain.frame_placement[frames[l]]
        local = vertices[l] @ P[:3, :3].T + P[:3, 3]
        reach = float(np.max(np.linalg.norm(local, axis=1)))
        anc = np.flatnonzero(chain.ancestors[k])
        for j in anc:
            if not chain.joints[j].revolute:
                lever[l, j] = 1.0
                continue
            below = [i for i in anc if i > j]
            lever[l, j] = reach + sum(trans[i] + slide[i] for i in below)
    return lever * (1.0 + 1e-9)


def _self_collision_pairs(robot: Robot, names: list[str], joint: np.ndarray, lever_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body pairs to check against each other: not pieces of one link, not disabled by the SRDF,
    and not rigidly attached or adjacent (relative pose set by at most one joint) unless one is an
    attached object; with each pair's relative speed bound."""
    chain = robot.chain
    disabled = robot.disabled_collision_pairs
    held = {a.name for a in getattr(robot, "attached", ())}  # attached objects: every pair but their touch links
    pairs, levers = [], []
    L = len(names)
    for a in range(L):
        for b in range(a + 1, L):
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

"""Signed distances between a robot and a scene: discrete, swept (TrajOpt's cast hull) and exact continuous.

:class:`CollisionChecker` is the façade the planner, IK and the optimizer's terms use; the work is
split by job:

* :mod:`armopt.collision.model` — the robot's typed collision model, built once per robot;
* :mod:`armopt.collision.obstacles` — the scene's obstacles as coal shapes and kernel arrays;
* :mod:`armopt.collision.broad_phase` — sphere lower bounds on every pair (compiled);
* :mod:`armopt.collision.narrow_phase` — coal distances, swept hulls, exact-geometry verdicts;
* :mod:`armopt.collision.path_check` — the exact continuous check (conservative advancement).

A link is one or more convex *bodies* (pieces of it, :mod:`armopt.collision.robot_geometry`), each
with its link's frame and joint; pieces of one link are never checked against each other, and contacts
name the link. The pieces contain the link's mesh, so they never miss a contact; where they find one,
the yes/no verdicts (:meth:`CollisionChecker.in_collision`, :meth:`CollisionChecker.check_path`,
:meth:`CollisionChecker.check_trajectory`) ask the exact geometry (triangle meshes as coal BVH models)
before calling it a collision.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from armopt._validate import positive_float
from armopt.collision.model import CollisionModel, collision_model
from armopt.collision.narrow_phase import (
    Contacts,
    NarrowPhase,
    SweptContacts,
    TrajectoryDistances,
    _swept_contacts,
    substep_configurations,
)
from armopt.collision.obstacles import ObstacleSet
from armopt.collision.path_check import PathCheck, PathValidator
from armopt.errors import InvalidInputError
from armopt.scene import Scene

if TYPE_CHECKING:
    from armopt.robot import Robot

__all__ = [
    "CONTACT_TOLERANCE",
    "DEFAULT_MAX_DISTANCE",
    "CollisionChecker",
    "Contacts",
    "PathCheck",
    "SweptContacts",
    "TrajectoryDistances",
    "substep_configurations",
]

#: Clearance [m] below which a configuration or a motion counts as in collision, for every verdict
#: (the planner's start/goal screen, IK's collision rejection, the exact path check): the exact
#: continuous check can certify a motion only where it keeps some clearance, so a start 0 < d ≤ this
#: from contact is refused at once rather than after seconds of attempts that cannot validate.
CONTACT_TOLERANCE = 1e-4
#: Default query distance [m]: pairs farther apart than this are not reported.
DEFAULT_MAX_DISTANCE = 0.05


class CollisionChecker:
    """Signed distances between ``robot`` and ``scene`` (and the robot with itself).

    A checker keeps scratch state (coal functors, transforms, swept hulls): use one from one
    thread at a time (a checker per thread; they share the robot's collision model).

    Args:
        robot: the robot; its collision bodies are its links' convex pieces
            (:func:`armopt.collision.robot_geometry.collision_bodies`).
        scene: the obstacles; changes to it are picked up at the next call.
        max_distance: default query distance [m] for :meth:`distances` and :meth:`trajectory_distances`.
        self_collision: check link–link pairs (the SRDF's disabled pairs and links whose relative pose
            depends on at most one joint are skipped).

    Attributes:
        model: the robot's :class:`~armopt.collision.model.CollisionModel` (shared by every checker on it).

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
        self.model: CollisionModel = collision_model(robot, self_collision)
        # Per checker: coal's distance functors keep state between calls, and the swept hulls are scratch.
        self._narrow = NarrowPhase(self.model, ObstacleSet.of(scene))
        self._validator = PathValidator(self.model, self._narrow)

    # ------------------------------------------------------------------ setup
    @property
    def link_names(self) -> list[str]:
        """The link of every collision body (a link's pieces share its name)."""
        return self.model.link_names

    @property
    def self_pairs(self) -> list[tuple[str, str]]:
        """The (link, link) names of every pair of convex pieces checked for self-collision, in the
        model's order (``model.self_pairs``): a link pair appears once per pair of their pieces;
        ``set(checker.self_pairs)`` gives the link pairs."""
        names = self.model.link_names
        return [(names[a], names[b]) for a, b in self.model.self_pairs]

    @property
    def obstacles(self) -> ObstacleSet:
        """The scene's obstacles as checked (padded), at the scene's current version."""
        return self._sync_scene()

    @property
    def obstacle_names(self) -> list[str]:
        return self._sync_scene().names

    def link_poses(self, Q: object) -> np.ndarray:
        """World poses (k, L, 4, 4) of the collision bodies at configurations Q (k, n)."""
        return self.model.link_poses(self.robot, self._configs(Q, single=False))

    def _sync_scene(self) -> ObstacleSet:
        obs = self._narrow.obstacles
        if obs.version != self.scene.version:
            obs = ObstacleSet.of(self.scene)
            self._narrow.set_obstacles(obs)
        return obs

    def _poses(self, Q: np.ndarray) -> np.ndarray:
        self._sync_scene()
        return self.model.link_poses(self.robot, Q)

    def reset(self) -> None:
        """Forget what earlier queries left behind: coal's distance functors keep warm-start state,
        so a reused checker's distances can differ from a fresh one's in their last digits (up to
        ~1e-7 m, measured on Fetch against a cylinder), enough to send an optimization elsewhere.
        :func:`armopt.plan` calls it on a checker it is given, so a plan does not depend on what
        the checker was asked before. Costs the functors' remaking on first use."""
        self._narrow.reset()

    # ------------------------------------------------------------------ public queries
    def distances(self, q: object, max_distance: float | None = None) -> Contacts:
        """Every robot–obstacle and robot–robot pair closer than ``max_distance`` [m] at ``q`` (n,),
        between convex bodies (a link's pieces contain its mesh: their distance is a lower bound on
        the mesh's, see :meth:`exact_clearance`)."""
        Q = self._configs(q, single=True)
        md = self.max_distance if max_distance is None else positive_float(max_distance, "max_distance", allow_zero=True)
        return self._narrow.discrete(self._poses(Q), md)[0]

    def min_distance(self, q: object) -> float:
        """Smallest signed distance [m] at ``q`` over all checked pairs of convex bodies (``inf`` with
        nothing to check); a lower bound on the exact meshes' distance."""
        Q = self._configs(q, single=True)
        return self._narrow.min_distance(self._poses(Q)[0])

    def in_collision(self, q: object, *, tolerance: float = CONTACT_TOLERANCE) -> bool:
        """True if any checked pair at ``q`` is closer than ``tolerance`` [m] (touching or
        penetrating with ``tolerance=0``): a contact of the convex pieces confirmed on the exact
        geometry (:meth:`exact_clearance`)."""
        Q = self._configs(q, single=True)
        tol = positive_float(tolerance, "tolerance", allow_zero=True)
        T = self._poses(Q)
        contacts = self._narrow.discrete(T, tol)[0]
        names = self.model.link_names
        seen = set()
        for l, o, s, d in zip(contacts.link.tolist(), contacts.other.tolist(), contacts.other_is_link.tolist(), contacts.distance):
            key = (names[l], names[o] if s else o, s)
            if d > tol or key in seen:
                continue
            seen.add(key)
            if self._narrow.exact(T[0], l, o, s, tol, distance=False) <= tol:
                return True
        return False

    def exact_clearance(self, q: object, link: str, other: str, margin: float = 0.0) -> float:
        """Clearance [m] between ``link`` and ``other`` (an obstacle, or a link) on the exact
        geometry at ``q``: 0.0 when they are closer than ``margin`` [m] (surfaces within the margin,
        or one wholly inside the other), else their exact surface distance (> margin)."""
        Q = self._configs(q, single=True)
        T = self._poses(Q)[0]
        names = self.model.link_names
        try:
            l = names.index(link)
        except ValueError:
            raise InvalidInputError(f"no collision link {link!r}; the links are {sorted(set(names))}") from None
        obstacles = self.obstacle_names
        if other in obstacles:
            return self._narrow.exact(T, l, obstacles.index(other), False, margin)
        if other in names:
            return self._narrow.exact(T, l, names.index(other), True, margin)
        raise InvalidInputError(f"{other!r} is neither an obstacle ({obstacles}) nor a collision link")

    def trajectory_distances(
        self, Q: object, max_distance: float | None = None, *, swept: bool = True, substeps: int = 1
    ) -> TrajectoryDistances:
        """Discrete distances at every waypoint and swept-hull distances over every segment of Q (T, n).

        This is the call the optimizer makes each iteration: one FK for the whole trajectory, a
        compiled broad phase, and coal only for the pairs within ``max_distance`` [m].
        ``substeps=k`` sweeps k hulls per segment, between its configurations at u = i/k: the hull of
        two poses misses the arc a rotating link bulges out by, and halving a segment quarters it.
        """
        Qa = self._configs(Q, single=False)
        md = self.max_distance if max_distance is None else positive_float(max_distance, "max_distance", allow_zero=True)
        if not isinstance(substeps, int) or substeps < 1:
            raise InvalidInputError(f"substeps must be a positive integer; got {substeps!r}")
        k = substeps if swept else 1
        T_all = self._poses(substep_configurations(Qa, k))  # every waypoint is every k-th pose
        disc, n1 = self._narrow.discrete(T_all[::k], md)
        if not swept:
            sw, n2 = _swept_contacts([]), 0
        else:
            sw, n2 = self._narrow.swept(T_all, md)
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

        Conservative advancement on every segment at once (:mod:`armopt.collision.path_check`):
        a probe's clearance below ``tolerance`` [m] counts as a collision, and between probes the
        motion keeps at least ``path_check.KEEP`` × tolerance; a segment still undecided after
        ``max_iterations`` steps counts as a collision too (never a false "free").
        """
        Qa = self._configs(Q, single=False)
        tol = positive_float(tolerance, "tolerance")
        if len(Qa) == 1:
            Qa = np.vstack([Qa, Qa])
        q0, dq = Qa[:-1], np.diff(Qa, axis=0)
        self._sync_scene()
        return self._validator.advance(lambda idx, u: q0[idx] + u[:, None] * dq[idx], np.abs(dq), tol, max_iterations)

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
        t0, h = trajectory.breaks[:-1], np.diff(trajectory.breaks)
        speed = trajectory.piece_peak_velocity() * h[:, None]
        self._sync_scene()
        return self._validator.advance(lambda idx, u: trajectory.sample(t0[idx] + u * h[idx])[0], speed, tol, max_iterations)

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

"""The exact continuous check: conservative advancement along joint-space segments or timed pieces.

At a configuration where a body's clearance is d, no point of it can reach an obstacle before the
joints have moved far enough for its fastest point to travel d; the bound on that speed per unit of
joint motion (:attr:`CollisionModel.motion_lever`, refined per probe by the compiled
:func:`armopt.kernels.collision.probe_bounds`) makes the check miss no collision between waypoints
(up to the tolerance). Contacts of the convex pieces are confirmed on the exact geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from armopt.collision.model import CollisionModel
from armopt.collision.narrow_phase import NarrowPhase
from armopt.kernels import collision as ck

#: Every probe keeps the tolerance; between probes the motion keeps at least this fraction of it (a
#: probe clears only as far as its clearance less KEEP × tolerance). Below 1, so that each probe
#: clears at least (1 − KEEP) × tolerance / speed and the check cannot crawl along a motion that
#: stays just above the tolerance; at 0 (before) the motion between probes could come closer
#: than the tolerance (at tolerance 0.1 m, a segment called free came 87 mm from a ball).
KEEP = 0.5
#: Conservative advancement places each probe this fraction of the last cleared radius beyond
#: the cleared prefix (the probe clears both ways; 1 − this is the slack for falling clearance).
LOOK_AHEAD = 0.6
#: Probes' sphere bounds at most this far [m] are replaced by the convex pieces' coal distances
#: (farther, the bound alone clears enough of the segment).
NARROW_DISTANCE = 0.05
#: Probes' sphere bounds beyond this [m] may come from a body's or a link's one enclosing sphere
#: (:class:`armopt.kernels.collision.SphereTree`): far pairs rarely limit the step, and Baxter's
#: 3437 self pairs then cost one distance per link pair instead of nine per body pair.
PROBE_CUTOFF = 0.15
#: With more bounds than this within NARROW_DISTANCE at one step (Baxter's and the UR5's pieces),
#: only those that can widen the step are refined (:meth:`PathValidator.refine`); with fewer, all
#: are (the selection costs more than a few coal calls; measured on the dev problems' segments).
REFINE_ALL = 24


@dataclass(frozen=True)
class PathCheck:
    """Result of the exact continuous check of a joint-space polyline.

    Attributes:
        collision_free: every probe of the motion is at least ``tolerance`` from a collision and every
            point between probes at least KEEP × tolerance (so no point of it touches anything).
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


class PathValidator:
    """Conservative advancement for one checker's model, narrow phase and obstacles."""

    def __init__(self, model: CollisionModel, narrow: NarrowPhase):
        self.model = model
        self.narrow = narrow

    def advance(self, configs, joint_speed: np.ndarray, tol: float, max_iterations: int) -> PathCheck:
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
        model, narrow = self.model, self.narrow
        S = len(joint_speed)
        speed_obs = joint_speed @ model.motion_lever.T  # (S, L): bound on link point speed per unit u
        speed_self = joint_speed @ model.self_lever.T  # (S, P)
        covered = np.zeros(S)  # [0, covered) of every piece is known to be free
        probe = np.zeros(S)
        pending_u, pending = np.full(S, np.inf), {}  # per piece: its earliest look-ahead contact
        active = np.ones(S, dtype=bool)
        min_seen = np.inf
        for it in range(1, max_iterations + 1):
            idx = np.flatnonzero(active)
            u = probe[idx]
            T, d_obs, d_self, A1, B2 = self.probe(configs(idx, u), joint_speed[idx])
            # Sphere bounds within NARROW_DISTANCE (with many of them, those within tol and then
            # those that can widen the step: refine) are replaced by the pieces' distances, and
            # those within tol confirmed on the exact geometry: that decides the contacts.
            many, near_obs, near_self = ck.near_entries(d_obs, d_self, NARROW_DISTANCE, tol, REFINE_ALL)
            near_obs, near_self = near_obs.tolist(), near_self.tolist()
            narrow.listed(T, near_obs, near_self, d_obs, d_self)
            self.confirm(T, d_obs, d_self, tol, near_obs, near_self)  # every bound within tol is listed
            if many:
                self.refine(T, d_obs, d_self, speed_obs[idx], speed_self[idx], A1, B2, tol)
            # Radius δ each probe clears (per body the larger of the two bounds' solutions) and its
            # smallest clearance, compiled: Baxter has 3437 self pairs per probe.
            radius, row_min = np.empty(len(idx)), np.empty(len(idx))
            ck.step_radii(d_obs, d_self, idx, speed_obs, speed_self, A1, B2, KEEP * tol, radius, row_min)
            if len(row_min):
                min_seen = min(min_seen, float(row_min.min()))
            at_front = u <= covered[idx]
            hit = row_min <= tol
            if np.any(hit & at_front):
                row = int(np.flatnonzero(hit & at_front)[np.argmin(idx[hit & at_front])])
                return self._contact(int(idx[row]), float(u[row]), d_obs[row], d_self[row], min_seen, it)
            for row in np.flatnonzero(hit).tolist():  # look-ahead contacts: kept until the prefix gets there
                s = int(idx[row])
                if u[row] < pending_u[s]:
                    pending_u[s], pending[s] = u[row], self._contact(s, float(u[row]), d_obs[row], d_self[row], min_seen, it)
            radius[hit] = 0.0  # a look-ahead probe in contact: advance from the prefix instead
            reaches = u - radius <= covered[idx]
            cov = np.where(reaches, np.maximum(covered[idx], u + radius), covered[idx])
            covered[idx] = cov
            # The prefix passed a look-ahead contact without touching first: that contact is the first.
            reached = idx[np.isfinite(pending_u[idx]) & (covered[idx] >= pending_u[idx])]
            if len(reached):
                return replace(pending[int(reached.min())], min_distance=min_seen, iterations=it)
            probe[idx] = np.minimum(np.where(reaches, cov + LOOK_AHEAD * radius, cov), 1.0)
            active[idx[cov >= 1.0]] = False
            if not active.any():
                return PathCheck(True, min_distance=min_seen, iterations=it)
        s = int(np.flatnonzero(active)[0])
        return PathCheck(False, s, float(covered[s]), None, None, min_seen, max_iterations)

    def refine(self, T, d_obs, d_self, sp_obs, sp_self, A1, B2, tol) -> None:
        """Replace sphere bounds in (tol, NARROW_DISTANCE] by the pieces' coal distances where that
        can widen the probe's step (in place): per probe, in the order of the step each bound
        allows, until the next bound's step is no smaller than the step found so far (a piece's
        distance is at least its sphere bound, so the step can only grow with it). Every value
        left is a lower bound on its pair's clearance, so the step stays conservative either way.
        A piece distance that comes out within ``tol`` is confirmed on the exact geometry like
        :meth:`confirm`'s: left unconfirmed, it was reported as a contact where the meshes were
        apart (a Fetch finger's piece 0.095 mm from its torso's, the meshes 2.2 mm; the UR5's
        forearm and wrist pieces overlapping by 0.05 mm at a start whose meshes are 6.7 mm apart)."""
        narrow, pairs = self.narrow, self.model.pair_list
        offsets, keys, steps, fixed = ck.refine_candidates(d_obs, d_self, sp_obs, sp_self, A1, B2, tol, NARROW_DISTANCE)
        n_obs = d_obs.shape[1] * d_obs.shape[2]
        memo: dict[tuple, float] = {}
        for a in np.flatnonzero(np.diff(offsets)).tolist():
            best = float(fixed[a])
            for key, step in zip(keys[offsets[a] : offsets[a + 1]].tolist(), steps[offsets[a] : offsets[a + 1]].tolist()):
                if step >= best:
                    break
                if key < n_obs:
                    l, o = divmod(key, d_obs.shape[2])
                    d = narrow.body_obstacle(T[a, l], l, o)
                    if d <= tol:  # the pieces within the tolerance: the exact geometry decides, as in confirm
                        d = self.confirmed(T, a, l, o, False, d, tol, memo)
                    d_obs[a, l, o] = d
                    step = ck.body_step(d, float(sp_obs[a, l]), float(A1[a, l]), float(B2[a, l]))
                else:
                    p = key - n_obs
                    i, j = pairs[p]
                    d = narrow.body_body(T[a], i, j, p)
                    if d <= tol:
                        d = self.confirmed(T, a, i, j, True, d, tol, memo)
                    d_self[a, p] = d
                    sp = float(sp_self[a, p])
                    step = max(d, 0.0) / sp if sp > 0 else math.inf
                best = min(best, step)

    def confirm(self, T: np.ndarray, d_obs: np.ndarray, d_self: np.ndarray, tol: float, obs: list, pairs: list) -> None:
        """Where a piece is within ``tol`` of an obstacle or another link, replace its clearance by
        the exact one of its link (in place): the pieces contain the mesh, so a mesh point in a piece
        is at least the link's exact clearance away, and the motion bounds of the piece still hold.
        Only the entries listed (``obs``: (a, l, o), ``pairs``: (a, p), row-major) are looked at."""
        memo: dict[tuple, float] = {}
        for a, l, o in obs:
            if d_obs[a, l, o] <= tol:
                d_obs[a, l, o] = self.confirmed(T, a, l, o, False, float(d_obs[a, l, o]), tol, memo)
        for a, p in pairs:
            if d_self[a, p] <= tol:
                i, j = self.model.pair_list[p]
                d_self[a, p] = self.confirmed(T, a, i, j, True, float(d_self[a, p]), tol, memo)

    def confirmed(self, T: np.ndarray, a: int, l: int, o: int, other_is_link: bool, d: float, tol: float, memo: dict) -> float:
        """A piece clearance ``d`` <= ``tol`` of body l and obstacle o (or body o) at probe a (body
        poses T (A, L, 4, 4)), as the exact geometry has it: the link's exact clearance if that is
        above ``tol``, else at most 0 (a contact). ``memo`` shares the exact answer between a
        link's pieces at one probe."""
        names = self.model.link_names
        key = (a, *sorted((names[l], names[o])), True) if other_is_link else (a, names[l], o, False)
        if key not in memo:
            memo[key] = self.narrow.exact(T[a], l, o, other_is_link, tol)
        return max(d, memo[key]) if memo[key] > tol else min(d, memo[key])

    def probe(self, Q: np.ndarray, joint_speed: np.ndarray) -> ck.ProbeOutput:
        """Body poses, sphere lower bounds and motion coefficients at configurations Q (A, n) with
        joint speeds (A, n) (:func:`armopt.kernels.collision.probe_bounds`)."""
        A, L = len(Q), self.model.n_bodies
        out = ck.ProbeOutput(
            np.empty((A, L, 4, 4)),
            np.empty((A, L, len(self.narrow.obstacles))),
            np.empty((A, len(self.model.self_pairs))),
            np.empty((A, L)),
            np.empty((A, L)),
        )
        ck.probe_bounds(
            np.ascontiguousarray(Q, dtype=float),
            np.ascontiguousarray(joint_speed, dtype=float),
            self.model.links,
            self.model.tree,
            self.narrow.obstacles.arrays,
            self.model.motion,
            PROBE_CUTOFF,
            out,
        )
        return out

    def _contact(self, piece: int, u: float, d_obs: np.ndarray, d_self: np.ndarray, min_seen: float, it: int) -> PathCheck:
        """The verdict for a contact found at parameter u of ``piece`` (d_obs: (L, O) its
        body–obstacle clearances there, d_self: (P,) its self pairs')."""
        link_clear = d_obs.min(axis=1) if d_obs.shape[1] else np.full(len(d_obs), np.inf)
        clear = np.concatenate([link_clear, d_self])  # (L + P,)
        col = int(np.argmin(clear))
        names = self.model.link_names
        if col < self.model.n_bodies:
            body = (names[col], self.narrow.obstacles.names[int(np.argmin(d_obs[col]))])
        else:
            a, b = self.model.self_pairs[col - self.model.n_bodies]
            body = (names[a], names[b])
        return PathCheck(False, piece, u, float(clear[col]), body, min_seen, it)

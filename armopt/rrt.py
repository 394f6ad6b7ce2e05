"""Sampling-based initialization: bidirectional RRT-Connect (Kuffner & LaValle, ICRA 2000) in joint space.

The planner's fallback when the straight-line and via-point initializations end in contact: a
collision-free path found by sampling, shortcut, and handed to the SQP as its starting trajectory
(and, exactly checked, kept as it is if the optimized path does not validate).

Edges are checked in a few batched calls (:meth:`CollisionChecker.trajectory_distances` of the
configurations every ``resolution`` along the edge, from its start, each required to keep ``margin``
from everything, convex pieces against obstacles and the robot itself). That is discrete: a contact
between two checked configurations can be missed, so the planner validates whatever it makes of
the path with the exact continuous check.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from armopt.collision import CollisionChecker
from armopt.errors import InvalidInputError


@dataclass(frozen=True)
class RRTOptions:
    """Parameters of :func:`rrt_connect` (chosen by hand on five Fetch and two Panda MotionBenchMaker
    dev problems, not tuned: resolution 0.04 → 0.08 doubled the samples drawn in the same time).

    Attributes:
        step: longest edge a tree grows by towards a sample [rad] (Euclidean in joint space).
        resolution: spacing of the configurations checked along an edge [rad] (largest joint change).
        margin: clearance every checked configuration and swept hull keeps [m] (above the validator's
            0.1 mm contact tolerance, so the discrete checks' gaps rarely hide a contact).
        max_samples: random samples at most.
        time_limit: wall-clock budget for growing the trees [s].
        shortcut_attempts: random shortcuts tried on the found path.
    """

    step: float = 0.5
    resolution: float = 0.08
    margin: float = 0.003
    max_samples: int = 3000
    time_limit: float = 3.0
    shortcut_attempts: int = 60


@dataclass(frozen=True)
class RRTResult:
    """Outcome of :func:`rrt_connect`.

    Attributes:
        path: (k, n) waypoints from start to goal after shortcutting (None if none was found).
        samples: random samples drawn; edges: edges checked; time: [s].
    """

    path: np.ndarray | None
    samples: int
    edges: int
    time: float


class _Tree:
    def __init__(self, root: np.ndarray, capacity: int = 256):
        self.q = np.empty((capacity, len(root)))
        self.q[0] = root
        self.parent = [-1]

    def __len__(self) -> int:
        return len(self.parent)

    def nearest(self, q: np.ndarray) -> int:
        d = self.q[: len(self)] - q
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def add(self, q: np.ndarray, parent: int) -> int:
        k = len(self)
        if k == len(self.q):
            self.q = np.vstack([self.q, np.empty_like(self.q)])
        self.q[k] = q
        self.parent.append(parent)
        return k

    def branch(self, k: int) -> list[np.ndarray]:
        out = []
        while k >= 0:
            out.append(self.q[k].copy())
            k = self.parent[k]
        return out  # from node k to the root


_CHUNK = 4  # configurations per batched check along an edge


class _EdgeChecker:
    """Discrete edge checks with a clearance margin, batched in chunks, counting the edges checked."""

    def __init__(self, checker: CollisionChecker, options: RRTOptions):
        self.checker, self.o, self.edges = checker, options, 0

    def free_prefix(self, a: np.ndarray, b: np.ndarray) -> float:
        """Fraction s in [0, 1] of the edge a → b known free (1.0: the whole edge; a negative
        number: not even its first checked configuration). Configurations are checked in chunks
        from ``a`` on, so a blocked edge costs little."""
        m = max(int(np.ceil(np.max(np.abs(b - a)) / self.o.resolution)), 1)
        s = np.linspace(0.0, 1.0, m + 1)[1:]
        self.edges += 1
        for c0 in range(0, m, _CHUNK):
            E = a + s[c0 : c0 + _CHUNK, None] * (b - a)
            d = self.checker.trajectory_distances(E, self.o.margin, swept=False).min_waypoint
            bad = d <= self.o.margin
            if bad.any():
                first = c0 + int(np.argmax(bad))
                return float(s[first - 1]) if first > 0 else -1.0
        return 1.0

    def free(self, a: np.ndarray, b: np.ndarray) -> bool:
        return self.free_prefix(a, b) >= 1.0


def rrt_connect(
    checker: CollisionChecker,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    rng: np.random.Generator,
    options: RRTOptions | None = None,
    *,
    time_limit: float | None = None,
) -> RRTResult:
    """A collision-free joint-space path from ``q_start`` to ``q_goal`` by RRT-Connect, shortcut.

    Args:
        checker: the robot's :class:`CollisionChecker` for the scene.
        q_start, q_goal: (n,) configurations (collision-free).
        rng: the random generator of the samples.
        options: :class:`RRTOptions`.
        time_limit: a tighter budget than ``options.time_limit`` [s] (the planner's remaining time).

    Returns:
        An :class:`RRTResult`; ``path`` is None when no path was found within the budget.
    """
    o = options or RRTOptions()
    if not isinstance(o, RRTOptions):
        raise InvalidInputError(f"options must be armopt.rrt.RRTOptions; got {type(o).__name__}")
    t0 = time.perf_counter()
    budget = o.time_limit if time_limit is None else min(o.time_limit, time_limit)
    robot = checker.robot
    lower, upper = robot.lower, robot.upper
    edges = _EdgeChecker(checker, o)
    q_start, q_goal = np.asarray(q_start, dtype=float), np.asarray(q_goal, dtype=float)
    from_start = _Tree(q_start)
    trees = [from_start, _Tree(q_goal)]
    samples = 0
    path = None
    while samples < o.max_samples and time.perf_counter() - t0 < budget:
        samples += 1
        a, b = trees
        q_rand = lower + rng.random(len(lower)) * (upper - lower)
        k_new = _extend(a, q_rand, edges, o.step)
        if k_new is not None:
            k_b, reached = _connect(b, a.q[k_new], edges, o.step)
            if reached:
                first, second = (a, b) if a is from_start else (b, a)
                k_first, k_second = (k_new, k_b) if a is from_start else (k_b, k_new)
                path = np.array(first.branch(k_first)[::-1] + second.branch(k_second)[1:])
                break
        trees.reverse()
    if path is not None:
        path = _shortcut(path, edges, rng, o.shortcut_attempts)
    return RRTResult(path, samples, edges.edges, time.perf_counter() - t0)


def _extend(tree: _Tree, q: np.ndarray, edges: _EdgeChecker, step: float) -> int | None:
    """Grow ``tree`` from its nearest node one ``step`` towards ``q``; the new node's index or None."""
    k = tree.nearest(q)
    a = tree.q[k]
    d = q - a
    dist = float(np.linalg.norm(d))
    if dist < 1e-9:
        return None
    b = a + d * min(1.0, step / dist)
    s = edges.free_prefix(a, b)
    if s <= 0.0:
        return None
    return tree.add(a + s * (b - a), k)


def _connect(tree: _Tree, q: np.ndarray, edges: _EdgeChecker, step: float) -> tuple[int, bool]:
    """Grow ``tree`` from its nearest node straight towards ``q`` as far as it is free (one batched
    check), adding a node every ``step``; (last node, whether ``q`` was reached)."""
    k = tree.nearest(q)
    a = tree.q[k].copy()
    s = edges.free_prefix(a, q)
    if s <= 0.0:
        return k, False
    dist = float(np.linalg.norm(q - a)) * s
    m = max(int(np.ceil(dist / step)), 1)
    for i in range(1, m + 1):
        k = tree.add(a + (s * i / m) * (q - a), k)
    return k, s >= 1.0


def _shortcut(path: np.ndarray, edges: _EdgeChecker, rng: np.random.Generator, attempts: int) -> np.ndarray:
    """Random shortcuts: a straight edge between two path points replaces what lies between them
    when it is free. Then every vertex that its neighbours can skip is dropped."""
    P = [p for p in path]
    for _ in range(attempts):
        if len(P) < 3:
            break
        i, j = sorted(rng.choice(len(P), 2, replace=False).tolist())
        if j - i < 2:
            continue
        if edges.free(P[i], P[j]):
            P = P[: i + 1] + P[j:]
    k = 1
    while k < len(P) - 1:
        if edges.free(P[k - 1], P[k + 1]):
            del P[k]
        else:
            k += 1
    return np.array(P)


def resample(path: np.ndarray, n_waypoints: int) -> np.ndarray:
    """The polyline through ``path`` (k, n) with points added on its segments, in proportion to
    their lengths, until it has ``n_waypoints`` (at least its own k vertices, which it keeps)."""
    k = len(path)
    if k >= n_waypoints:
        return path.copy()
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    extra = n_waypoints - k
    share = seg / max(seg.sum(), 1e-12) * extra
    add = np.floor(share).astype(int)
    for idx in np.argsort(-(share - add))[: extra - add.sum()]:
        add[idx] += 1
    out = [path[0]]
    for i in range(k - 1):
        for s in np.linspace(0.0, 1.0, add[i] + 2)[1:]:
            out.append(path[i] + s * (path[i + 1] - path[i]))
    return np.array(out)

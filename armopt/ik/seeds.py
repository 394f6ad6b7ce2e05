"""Seeds for IK: the stored configurations whose frame poses lie nearest the target.

A table of configurations sampled uniformly within the limits, with their FK, is built once per
(robot, frame) and cached; a query returns the configurations nearest a target in a pose metric
(position [m] plus 0.4 m per unit of rotation-matrix difference). Starting LM there instead of at a
fixed or random configuration cuts iterations several-fold and makes failures rarer.
"""

from __future__ import annotations

import threading

import numpy as np
from scipy.spatial import cKDTree

#: Stored configurations per (robot, frame).
TABLE_SIZE = 8192
#: Metres of position error that weigh as much as a unit difference in the rotation columns
#: (0.4 gave the fewest restarts on random Panda targets among 0.05–0.4).
ROTATION_SCALE = 0.4
#: Approximate neighbours (each within (1 + eps) of the true k-th distance): a third of the
#: query time of the exact search, and the same first seed for 99 % of random Panda targets.
QUERY_EPS = 1.0

_LOCK = threading.Lock()


def _features(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[..., :3, 3], ROTATION_SCALE * T[..., :3, 0], ROTATION_SCALE * T[..., :3, 2]], axis=-1)


class SeedTable:
    """Nearest stored configurations for a pose target."""

    def __init__(self, robot, frame_id: int, size: int = TABLE_SIZE, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.Q = robot.random_configurations(size, rng)
        T = robot.chain.frame_poses(self.Q, np.array([frame_id]))[:, 0]
        self.tree = cKDTree(_features(T))

    def nearest(self, T_target: np.ndarray, k: int = 1) -> np.ndarray:
        """(k, n) for one target (4, 4), or (m, k, n) for targets (m, 4, 4), nearest first."""
        _, idx = self.tree.query(_features(T_target), k=k, eps=QUERY_EPS)
        return self.Q[idx] if k > 1 else self.Q[idx][..., None, :]


def seed_table(robot, frame_id: int) -> SeedTable:
    """The cached table of ``robot`` for ``frame_id`` (built on first use)."""
    with _LOCK:
        tables = robot.__dict__.setdefault("_ik_seed_tables", {})
        table = tables.get(frame_id)
        if table is None:
            table = tables[frame_id] = SeedTable(robot, frame_id)
    return table

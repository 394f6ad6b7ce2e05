"""Rigid transforms. Quaternions are (w, x, y, z); poses are 4×4 ``T_world_<frame>`` matrices."""

from __future__ import annotations

import math

import numpy as np

from armopt._validate import as_float_array, as_float_list
from armopt.errors import InvalidInputError


def quat_wxyz_to_matrix(quaternion_wxyz: object, *, name: str = "quaternion_wxyz") -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion.

    The quaternion is normalized; one whose norm is off by more than 1 % is rejected as a likely
    mistake (e.g. xyzw order or Euler angles).

    Raises:
        InvalidInputError: not 4 finite numbers, zero, or far from unit norm.
    """
    return np.array(_rotation_rows(quaternion_wxyz, name))


def _rotation_rows(quaternion_wxyz: object, name: str) -> list[list[float]]:
    q = as_float_list(quaternion_wxyz, name, 4)  # (4 scalars: plain floats are faster)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not 0.99 <= norm <= 1.01:
        raise InvalidInputError(f"{name} must be a unit quaternion (w, x, y, z); got norm {norm:.4g} for {q}")
    w, x, y, z = (c / norm for c in q)
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) quaternion of a rotation matrix, with w >= 0."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def pose_to_matrix(position: object, quaternion_wxyz: object = (1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """4×4 transform from a position [m] and a (w, x, y, z) quaternion."""
    r = _rotation_rows(quaternion_wxyz, "quaternion_wxyz")
    p = as_float_list(position, "position", 3)
    return np.array([r[0] + [p[0]], r[1] + [p[1]], r[2] + [p[2]], [0.0, 0.0, 0.0, 1.0]])


def matrix_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, quaternion_wxyz) of a 4×4 transform."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].copy(), matrix_to_quat_wxyz(T[:3, :3])


_EYE3 = np.eye(3)


def as_transform(T: object, name: str = "T") -> np.ndarray:
    """Check that ``T`` is a finite 4×4 rigid transform (orthonormal rotation, last row 0 0 0 1)."""
    M = as_float_array(T, name, (4, 4))
    R = M[:3, :3]
    G = R.T @ R - _EYE3
    last = M[3].tolist()
    if max(abs(last[0]), abs(last[1]), abs(last[2]), abs(last[3] - 1.0)) > 1e-9 or max(G.max(), -G.min()) > 1e-6:
        raise InvalidInputError(f"{name} must be a rigid 4×4 transform (orthonormal rotation, last row [0, 0, 0, 1])")
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0:
        raise InvalidInputError(f"{name} has a reflection (det R = -1); a rotation is required")
    return M


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ω with exp([ω]×) = R, for a batch (..., 3, 3); |ω| in [0, π].

    θ = atan2(sin, cos) from the antisymmetric and the trace parts (acos of the trace alone loses
    half the digits near π: 8e-6 rad at θ = π − 1e-5); within 1e-6 of π the axis comes from the
    symmetric part, its sign from the antisymmetric one.
    """
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = 0.5 * np.linalg.norm(v, axis=-1)
    theta = np.arctan2(sin, cos)
    small = sin < 1e-6
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin)))
    w = v * scale[..., None]
    near_pi = small & (cos < 0)
    if np.any(near_pi):
        # θ ≈ π: R + Rᵀ = 2 cos I + 2 (1 − cos) aaᵀ; its row of the largest |aᵢ| is ∝ a.
        Rp = R[near_pi]
        i = np.argmax(np.diagonal(Rp, axis1=-2, axis2=-1), axis=-1)
        rows = Rp[np.arange(len(i)), i] + Rp[np.arange(len(i)), :, i]
        rows[np.arange(len(i)), i] -= 2.0 * cos[near_pi]
        axis = rows / np.linalg.norm(rows, axis=-1, keepdims=True)
        axis *= np.where(np.einsum("ki,ki->k", axis, v[near_pi]) < 0, -1.0, 1.0)[:, None]
        w[near_pi] = axis * theta[near_pi][..., None]
    return w

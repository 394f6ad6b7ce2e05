"""Forward kinematics of one kinematic tree of 1-DOF joints, compiled: armopt's only FK.

Every pose armopt computes (``Robot.fk``, batched link poses for the collision checker and the
optimizer, IK's residuals, the continuous check's probes) goes through :func:`joint_frames`;
pinocchio builds the model and is the reference the tests hold this to.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from armopt.kernels._jit import JIT


class ChainArrays(NamedTuple):
    """A kinematic tree as contiguous arrays (:attr:`armopt.kinematics.KinematicChain.kernel_arrays`).

    Joint j's local rotation at q is ``A[j] + sin q · B[j] + (1 − cos q) · C[j]`` and its local
    origin ``t[j] + q · slide[j]``, both in its parent joint's frame.

    Attributes:
        parent: (n,) int64, index of the parent joint (−1: the world).
        A, B, C: (n, 3, 3) rotation terms. t, slide: (n, 3) translation terms.
        axis: (n, 3) unit axis in the joint's own frame. revolute: (n,) bool (False: prismatic).
        ancestors: (n, n) bool, [j, i]: joint i moves joint j's frame (i == j included).
    """

    parent: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    t: np.ndarray
    slide: np.ndarray
    axis: np.ndarray
    revolute: np.ndarray
    ancestors: np.ndarray


@njit(**JIT)
def joint_frames(q, chain, R, p):
    """World rotation R (n, 3, 3) and origin p (n, 3) of every joint frame at q (n,)."""
    parent, A, B, C, t, slide = chain.parent, chain.A, chain.B, chain.C, chain.t, chain.slide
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


@njit(**JIT)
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


@njit(**JIT)
def joint_poses(Q, chain, out):
    """World poses out (k, n, 4, 4) of every joint frame at configurations Q (k, n)."""
    k, n = Q.shape
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    for i in range(k):
        joint_frames(Q[i], chain, R, p)
        for j in range(n):
            for a in range(3):
                for b in range(3):
                    out[i, j, a, b] = R[j, a, b]
                out[i, j, a, 3] = p[j, a]
                out[i, j, 3, a] = 0.0
            out[i, j, 3, 3] = 1.0


@njit(**JIT)
def write_pose(Rf, pf, T):
    """The 4×4 homogeneous transform T of rotation Rf (3, 3) and position pf (3,), in place."""
    for a in range(3):
        for b in range(3):
            T[a, b] = Rf[a, b]
        T[a, 3] = pf[a]
        T[3, a] = 0.0
    T[3, 3] = 1.0


@njit(**JIT)
def frame_poses(Q, chain, frame_joint, placement, out):
    """World poses out (k, F, 4, 4) of F frames, each with ``placement`` (F, 4, 4) on joint
    ``frame_joint`` (F,) (−1: the world), at configurations Q (k, n)."""
    k, n = Q.shape
    F = frame_joint.shape[0]
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    Rf = np.empty((3, 3))
    pf = np.empty(3)
    for i in range(k):
        joint_frames(Q[i], chain, R, p)
        for f in range(F):
            frame_pose(R, p, frame_joint[f], placement[f], Rf, pf)
            write_pose(Rf, pf, out[i, f])


@njit(**JIT)
def point_jacobian(joint_poses, chain, joint, points, J):
    """World-aligned Jacobians J (k, 6, n) [v; ω] of world points (k, 3) rigidly attached to joint
    ``joint``'s frame (−1: the world, J = 0), from the joint poses (k, n, 4, 4)."""
    k, n = joint_poses.shape[0], joint_poses.shape[1]
    axis, revolute, anc = chain.axis, chain.revolute, chain.ancestors
    for m in range(k):
        for i in range(n):
            for r in range(6):
                J[m, r, i] = 0.0
            if joint < 0 or not anc[joint, i]:
                continue
            P = joint_poses[m, i]
            a0 = P[0, 0] * axis[i, 0] + P[0, 1] * axis[i, 1] + P[0, 2] * axis[i, 2]
            a1 = P[1, 0] * axis[i, 0] + P[1, 1] * axis[i, 1] + P[1, 2] * axis[i, 2]
            a2 = P[2, 0] * axis[i, 0] + P[2, 1] * axis[i, 1] + P[2, 2] * axis[i, 2]
            if revolute[i]:
                d0, d1, d2 = points[m, 0] - P[0, 3], points[m, 1] - P[1, 3], points[m, 2] - P[2, 3]
                J[m, 0, i] = a1 * d2 - a2 * d1
                J[m, 1, i] = a2 * d0 - a0 * d2
                J[m, 2, i] = a0 * d1 - a1 * d0
                J[m, 3, i], J[m, 4, i], J[m, 5, i] = a0, a1, a2
            else:
                J[m, 0, i], J[m, 1, i], J[m, 2, i] = a0, a1, a2


@njit(**JIT)
def normal_jacobians(joint_poses, chain, waypoint, joint, points, normals, out):
    """out (m, n): nᵀ J_v for m world points, row r the point ``points[r]`` rigidly attached to
    joint ``joint[r]``'s frame (−1: the world, a zero row) at the joint poses
    ``joint_poses[waypoint[r]]`` (K, n, 4, 4), projected on ``normals[r]``: the gradient of a
    signed distance along n with respect to the joints (the translational rows of
    :func:`point_jacobian`, without forming them)."""
    n = joint_poses.shape[1]
    axis, revolute, anc = chain.axis, chain.revolute, chain.ancestors
    for r in range(points.shape[0]):
        j = joint[r]
        for i in range(n):
            out[r, i] = 0.0
            if j < 0 or not anc[j, i]:
                continue
            P = joint_poses[waypoint[r], i]
            a0 = P[0, 0] * axis[i, 0] + P[0, 1] * axis[i, 1] + P[0, 2] * axis[i, 2]
            a1 = P[1, 0] * axis[i, 0] + P[1, 1] * axis[i, 1] + P[1, 2] * axis[i, 2]
            a2 = P[2, 0] * axis[i, 0] + P[2, 1] * axis[i, 1] + P[2, 2] * axis[i, 2]
            if revolute[i]:
                d0, d1, d2 = points[r, 0] - P[0, 3], points[r, 1] - P[1, 3], points[r, 2] - P[2, 3]
                v0, v1, v2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
            else:
                v0, v1, v2 = a0, a1, a2
            out[r, i] = normals[r, 0] * v0 + normals[r, 1] * v1 + normals[r, 2] * v2

"""Forward kinematics and Jacobians of the planning group, for one or many configurations.

The chain is read off pinocchio's reduced model (every joint outside the group locked), so it is
exactly pinocchio's kinematics (tests/test_kinematics.py holds poses and Jacobians to pinocchio's).
Poses come from the one compiled FK, :mod:`armopt.kernels.kinematics`, which the IK and collision
kernels share; the Jacobian of points on a link is assembled here from those joint poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from armopt.errors import RobotModelError
from armopt.kernels import kinematics as fk_kernels
from armopt.kernels.kinematics import ChainArrays


@dataclass(frozen=True)
class _Joint:
    parent: int  # index into the chain's joints, -1 for the world
    placement: np.ndarray  # 4×4, parent joint frame -> this joint frame at q = 0
    axis: np.ndarray  # unit axis in this joint's frame
    revolute: bool  # False: prismatic
    continuous: bool  # pinocchio stores (cos, sin) for continuous joints


class KinematicChain:
    """Kinematics of a pinocchio model whose joints are all 1-DOF (revolute, continuous, prismatic).

    Args:
        model: a pinocchio model, typically the planning group's reduced model.

    Frames are pinocchio frames; every frame is rigidly attached to one joint (or the world).
    """

    def __init__(self, model: pin.Model):
        data = model.createData()
        joints = []
        for j in range(1, model.njoints):
            jm = model.joints[j]
            S = np.asarray(data.joints[j].S).reshape(6)
            lin, ang = S[:3], S[3:]
            revolute = bool(np.linalg.norm(ang) > 0.5)
            axis = ang if revolute else lin
            if not np.linalg.norm(axis) > 1e-9:
                raise RobotModelError(f"joint {model.names[j]!r} has a zero axis; give its <axis xyz> a nonzero direction")
            joints.append(
                _Joint(
                    parent=model.parents[j] - 1,
                    placement=np.asarray(model.jointPlacements[j].homogeneous),
                    axis=axis / np.linalg.norm(axis),
                    revolute=revolute,
                    continuous=jm.nq == 2,
                )
            )
        self.joints = joints
        self.n = len(joints)
        # Local rotation of joint j at angle θ: P_R exp(θ[a]×) = A + sin θ · B + (1 − cos θ) · C.
        A: list[np.ndarray] = []
        B: list[np.ndarray] = []
        C: list[np.ndarray] = []
        t: list[np.ndarray] = []
        slide: list[np.ndarray] = []
        for jt in joints:
            PR, Pt = jt.placement[:3, :3], jt.placement[:3, 3]
            K = np.array([[0, -jt.axis[2], jt.axis[1]], [jt.axis[2], 0, -jt.axis[0]], [-jt.axis[1], jt.axis[0], 0]])
            A.append(PR)
            B.append(PR @ K if jt.revolute else np.zeros((3, 3)))
            C.append(PR @ K @ K if jt.revolute else np.zeros((3, 3)))
            t.append(Pt)
            slide.append(np.zeros(3) if jt.revolute else PR @ jt.axis)
        self._A: np.ndarray = np.array(A).reshape(-1, 3, 3)
        self._B: np.ndarray = np.array(B).reshape(-1, 3, 3)
        self._C: np.ndarray = np.array(C).reshape(-1, 3, 3)
        self._t: np.ndarray = np.array(t).reshape(-1, 3)
        self._slide: np.ndarray = np.array(slide).reshape(-1, 3)
        self.frame_names = [f.name for f in model.frames]
        self.frame_joint = np.array([f.parentJoint - 1 for f in model.frames], dtype=np.int64)
        self.frame_placement = np.array([np.asarray(f.placement.homogeneous) for f in model.frames])
        # ancestors[j, i]: joint i moves joint j's frame (i == j included).
        anc = np.zeros((self.n, self.n), dtype=bool)
        for j, jt in enumerate(joints):
            anc[j, j] = True
            if jt.parent >= 0:
                anc[j] |= anc[jt.parent]
        self.ancestors = anc
        #: The chain as contiguous arrays, for the compiled kernels (:mod:`armopt.kernels`).
        self.kernel_arrays = ChainArrays(
            np.array([jt.parent for jt in joints], dtype=np.int64),
            np.ascontiguousarray(self._A),
            np.ascontiguousarray(self._B),
            np.ascontiguousarray(self._C),
            np.ascontiguousarray(self._t),
            np.ascontiguousarray(self._slide),
            np.array([jt.axis for jt in joints], dtype=float).reshape(-1, 3),
            np.array([jt.revolute for jt in joints], dtype=np.bool_),
            anc,
        )

    def joint_poses(self, Q: np.ndarray) -> np.ndarray:
        """World poses of every joint frame, (k, n, 4, 4), for configurations Q (k, n)."""
        Q = np.ascontiguousarray(Q, dtype=float)
        out = np.empty((Q.shape[0], self.n, 4, 4))
        fk_kernels.joint_poses(Q, self.kernel_arrays, out)
        return out

    def frame_poses(self, Q: np.ndarray, frame_ids: np.ndarray) -> np.ndarray:
        """World poses (k, F, 4, 4) of the frames ``frame_ids`` for configurations Q (k, n)."""
        Q = np.ascontiguousarray(Q, dtype=float)
        ids = np.asarray(frame_ids, dtype=np.int64)
        out = np.empty((Q.shape[0], len(ids), 4, 4))
        fk_kernels.frame_poses(
            Q, self.kernel_arrays, np.ascontiguousarray(self.frame_joint[ids]), np.ascontiguousarray(self.frame_placement[ids]), out
        )
        return out

    def jacobian(self, Q: np.ndarray, frame_id: int, joint_poses: np.ndarray | None = None) -> np.ndarray:
        """World-aligned Jacobian (k, 6, n) of a frame's origin: rows are [v; ω]."""
        Tj = self.joint_poses(Q) if joint_poses is None else joint_poses
        fj, P = self.frame_joint[frame_id], self.frame_placement[frame_id]
        origin = np.broadcast_to(P[:3, 3], (len(Tj), 3)) if fj < 0 else Tj[:, fj, :3, :3] @ P[:3, 3] + Tj[:, fj, :3, 3]
        return self.point_jacobian(Tj, fj, origin)

    def point_jacobian(self, joint_poses: np.ndarray, joint: int, points: np.ndarray) -> np.ndarray:
        """Jacobian (k, 6, n) of world points (k, 3) rigidly attached to ``joint``'s frame (compiled:
        :func:`armopt.kernels.kinematics.point_jacobian`)."""
        Tj = np.ascontiguousarray(joint_poses, dtype=float)
        J = np.empty((Tj.shape[0], 6, self.n))
        fk_kernels.point_jacobian(Tj, self.kernel_arrays, int(joint), np.ascontiguousarray(points, dtype=float).reshape(-1, 3), J)
        return J

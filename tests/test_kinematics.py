"""armopt's one forward kinematics (the compiled kernel behind Robot.fk, Robot.jacobian and every
batched pose) against pinocchio on random configurations: a serial arm and a branched two-arm tree."""

import numpy as np
import pinocchio as pin
import pytest

import armopt
from tests.conftest import BENCH, need_bench


@pytest.fixture(scope="module")
def baxter() -> armopt.Robot:
    need_bench()
    d = BENCH / "robots" / "baxter_mbm"
    return armopt.Robot.from_urdf(d / "baxter.urdf", d / "baxter.srdf", [d], group="both_arms")


def _pinocchio_q(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """q as pinocchio's configuration vector ((cos, sin) for continuous joints)."""
    out = np.empty(model.nq)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq == 2:
            out[jm.idx_q], out[jm.idx_q + 1] = np.cos(q[jm.idx_v]), np.sin(q[jm.idx_v])
        else:
            out[jm.idx_q] = q[jm.idx_v]
    return out


def _frames(robot: armopt.Robot) -> list[str]:
    """The group's tips and a spread of other frames, down every branch."""
    names = list(robot.frame_names)
    return sorted(set(robot.tip_links) | set(names[:: max(1, len(names) // 12)]))


@pytest.mark.parametrize("name", ["panda", "iiwa", "ur5e", "baxter"])
def test_poses_and_jacobians_equal_pinocchio(name, request, rng):
    robot = request.getfixturevalue(name)
    if name == "baxter":
        assert robot.n == 14 and len(robot.tip_links) == 2  # a tree: both arms from the torso
    model, data = robot.model, robot.model.createData()
    Q = robot.random_configurations(12, rng)
    frames = _frames(robot)
    for frame in frames:
        fid = robot.frame_id(frame)
        T_batch, J_batch = robot.fk(Q, frame), robot.jacobian(Q, frame)
        for k, q in enumerate(Q):
            pq = _pinocchio_q(model, q)
            pin.framesForwardKinematics(model, data, pq)
            T_ref = data.oMf[fid].homogeneous
            J_ref = pin.computeFrameJacobian(model, data, pq, fid, pin.LOCAL_WORLD_ALIGNED)
            for T, J in ((robot.fk(q, frame), robot.jacobian(q, frame)), (T_batch[k], J_batch[k])):
                np.testing.assert_allclose(T[:3, 3], T_ref[:3, 3], atol=1e-12, err_msg=frame)
                np.testing.assert_allclose(T[:3, :3], T_ref[:3, :3], atol=1e-12, err_msg=frame)
                np.testing.assert_allclose(J, J_ref, atol=1e-12, err_msg=frame)
    # Joint frames too (what the IK and collision kernels compose from).
    Tj = robot.chain.joint_poses(Q)
    for k, q in enumerate(Q):
        pin.forwardKinematics(model, data, _pinocchio_q(model, q))
        for j in range(robot.n):
            np.testing.assert_allclose(Tj[k, j], data.oMi[j + 1].homogeneous, atol=1e-12)


def test_arms_of_a_tree_move_independently(baxter, rng):
    """Each arm's tip depends only on its own arm's joints (the tree's branches are kept apart)."""
    left, right = sorted(baxter.tip_links)
    q = baxter.random_configurations(1, rng)[0]
    J_left, J_right = baxter.jacobian(q, left), baxter.jacobian(q, right)
    moves_left, moves_right = np.any(J_left != 0, axis=0), np.any(J_right != 0, axis=0)
    assert moves_left.sum() == 7 and moves_right.sum() == 7 and not np.any(moves_left & moves_right)

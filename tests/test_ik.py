import numpy as np
import pinocchio as pin
import pytest

import armopt
from armopt.ik import IKOptions, IKStatus, PoseTarget, residual_and_jacobian, solve_batch, solve_ik
from armopt.ik.solvers import Method, PoseProblem
from armopt.transforms import matrix_to_pose

METHODS = ["lm", "gauss_newton", "gradient"]


def _targets(robot, k, seed, frame="panda_grasptarget"):
    Q = robot.random_configurations(k, np.random.default_rng(seed))
    return Q, robot.fk(Q, frame)


@pytest.mark.parametrize("method", METHODS)
def test_each_method_converges_on_known_targets(panda, method):
    _, T = _targets(panda, 6 if method != "gradient" else 3, 7)
    for T_goal in T:
        res = solve_ik(panda, T_goal, frame="panda_grasptarget", method=method)
        assert res.success and res.status is IKStatus.SUCCESS and res.method == method
        assert res.position_error <= 1e-4 and res.orientation_error <= 1e-3
        T_got = panda.fk(res.q, "panda_grasptarget")
        assert np.linalg.norm(T_got[:3, 3] - T_goal[:3, 3]) <= 1e-4
        assert panda.within_limits(res.q)


@pytest.mark.parametrize("method", METHODS)
def test_cost_falls_at_every_accepted_step(panda, method):
    _, T = _targets(panda, 1, 3)
    problem = PoseProblem(panda, panda.frame_id("panda_grasptarget"), PoseTarget.make(T[0]), IKOptions())
    problem.max_iterations = 50 if method != "gradient" else 400
    trace = np.full(problem.max_iterations + 1, np.nan)  # the kernel writes rᵀr of every evaluation
    res = problem.solve(Method(method), (panda.lower + panda.upper) / 2, trace)
    costs = trace[: res.iterations + 1]
    assert np.all(np.isfinite(costs)) and np.all(np.isnan(trace[res.iterations + 1 :]))
    # The solver returns the best configuration it evaluated, and that is far below the seed's cost:
    # LM and Gauss-Newton converge from the middle of the limits, gradient descent falls > 1000x.
    best = np.minimum.accumulate(costs)
    assert res.cost == pytest.approx(best[-1]) and res.cost <= 1e-3 * costs[0]
    assert np.sum(np.diff(best) < 0) >= 2  # it improved more than once
    if method != "gradient":
        assert res.converged and res.position_error <= 1e-4 and res.orientation_error <= 1e-3
    r = problem.evaluate(res.q, jacobian=False)[0]
    assert float(r @ r) == pytest.approx(res.cost)


def test_residual_jacobian_matches_finite_differences(panda, rng):
    for _ in range(5):
        q = panda.random_configurations(1, rng)[0]
        T_goal = panda.fk(panda.random_configurations(1, rng)[0])
        w = rng.uniform(0.2, 2.0, 6)
        problem = PoseProblem(panda, panda.frame_id(None), PoseTarget(T_goal, w), IKOptions())
        r, J, _, _ = problem.evaluate(q)
        h = 1e-6
        fd = np.stack([(problem.evaluate(q + h * e, False)[0] - problem.evaluate(q - h * e, False)[0]) / (2 * h) for e in np.eye(7)], 1)
        np.testing.assert_allclose(J, fd, atol=1e-6)
        # The compiled residual and Jacobian agree with the batched numpy ones.
        Tq, Jq = panda.fk(q[None]), panda.jacobian(q[None])
        rb, Jb = residual_and_jacobian(Tq, Jq, T_goal[None], w[None])
        np.testing.assert_allclose(rb[0], r, atol=1e-10)
        np.testing.assert_allclose(Jb[0], J, atol=1e-9)


def test_joint_limits_hold_even_when_the_target_needs_more(panda):
    # The arm stretched up; with the elbow (joint 4) forced to bend at least 2 rad it cannot reach.
    q = panda.named_states["extended"].copy()
    T = panda.fk(q)
    robot = armopt.Robot.from_urdf(panda.source, package_dirs=panda.package_dirs)
    robot.upper = robot.upper.copy()
    robot.upper[3] = -2.0
    res = solve_ik(robot, T, options=IKOptions(max_attempts=5))
    assert robot.within_limits(res.q)
    assert not res.success and res.status is IKStatus.NOT_CONVERGED


def test_unreachable_target_fails_with_best_configuration(panda):
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.5]  # 3 m away: the Panda reaches ~0.85 m
    res = solve_ik(panda, T, options=IKOptions(max_attempts=4))
    assert not res.success and res.status is IKStatus.NOT_CONVERGED
    assert panda.within_limits(res.q) and res.position_error > 1.5 and res.attempts == 4


def test_position_only_and_free_tool_axis_targets(panda, rng):
    _, T = _targets(panda, 3, 11)
    for T_goal in T:
        res = solve_ik(panda, T_goal, weights=[1, 1, 1, 0, 0, 0])
        assert res.success
        np.testing.assert_allclose(panda.fk(res.q)[:3, 3], T_goal[:3, 3], atol=1e-4)
        # Free yaw about the target's z: the tool axis matches, the rotation about it is free.
        spun = T_goal.copy()
        c, s = np.cos(0.7), np.sin(0.7)
        spun[:3, :3] = T_goal[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        res = solve_ik(panda, spun, weights=[1, 1, 1, 1, 1, 0])
        assert res.success
        got = panda.fk(res.q)
        assert np.degrees(np.arccos(np.clip(got[:3, 2] @ T_goal[:3, 2], -1, 1))) < 0.2


def test_position_quaternion_targets_and_normalization(panda):
    q = panda.named_states["ready"]
    pos, quat = matrix_to_pose(panda.fk(q))
    res = solve_ik(panda, (pos, quat * 1.004))  # within 1 % of unit: normalized
    assert res.success
    with pytest.raises(armopt.InvalidInputError, match="unit quaternion"):
        solve_ik(panda, (pos, quat * 1.5))


def test_n_solutions_are_distinct(panda):
    q = panda.named_states["ready"]
    res = solve_ik(panda, panda.fk(q), n_solutions=3)
    assert res.success and len(res.solutions) == 3
    for i in range(3):
        for j in range(i):
            assert np.max(np.abs(res.solutions[i] - res.solutions[j])) > 0.1
        np.testing.assert_allclose(panda.fk(res.solutions[i])[:3, 3], panda.fk(q)[:3, 3], atol=1e-4)


def test_collision_aware_ik_avoids_the_obstacle(panda):
    q = panda.named_states["ready"]
    T = panda.fk(q)
    free = solve_ik(panda, T, q0=q)
    np.testing.assert_allclose(free.q, q, atol=1e-9)  # the seed is already a solution
    # Put a box around that solution's elbow: the same answer would now collide.
    elbow = panda.fk(q, "panda_link4")[:3, 3]
    scene = armopt.Scene()
    scene.add_sphere("blocker", 0.08, position=elbow)
    checker = armopt.CollisionChecker(panda, scene)
    assert checker.in_collision(free.q)
    aware = solve_ik(panda, T, q0=q, scene=scene)
    assert aware.success and not checker.in_collision(aware.q)
    np.testing.assert_allclose(panda.fk(aware.q)[:3, 3], T[:3, 3], atol=1e-4)


def test_target_inside_an_obstacle_reports_collision(panda):
    q = panda.named_states["ready"]
    T = panda.fk(q)
    scene = armopt.Scene()
    scene.add_sphere("engulf", 0.2, position=T[:3, 3])
    res = solve_ik(panda, T, scene=scene, options=IKOptions(max_attempts=6))
    assert not res.success and res.status is IKStatus.IN_COLLISION


def test_batch_solves_every_target_within_limits(panda):
    Q, T = _targets(panda, 200, 21)
    res = solve_batch(panda, T, frame="panda_grasptarget")
    assert res.q.shape == (200, 7) and res.success.all()
    assert np.all(panda.within_limits(res.q))
    got = panda.fk(res.q, "panda_grasptarget")
    assert np.max(np.linalg.norm(got[:, :3, 3] - T[:, :3, 3], axis=1)) <= 1e-4
    assert np.all(res.position_error <= 1e-4) and np.all(res.orientation_error <= 1e-3)


def test_batched_fk_and_jacobian_equal_pinocchio(ur5e, rng):
    Q = ur5e.random_configurations(8, rng)
    data = ur5e.model.createData()
    fid = ur5e.frame_id(None)
    T, J = ur5e.fk(Q), ur5e.jacobian(Q)
    for k, q in enumerate(Q):
        pin.computeJointJacobians(ur5e.model, data, q)
        pin.updateFramePlacements(ur5e.model, data)
        np.testing.assert_allclose(T[k], data.oMf[fid].homogeneous, atol=1e-12)
        np.testing.assert_allclose(J[k], pin.getFrameJacobian(ur5e.model, data, fid, pin.LOCAL_WORLD_ALIGNED), atol=1e-12)


def test_six_dof_arm(ur5e):
    Q, T = _targets(ur5e, 20, 5, None)
    res = solve_batch(ur5e, T)
    assert res.success.mean() >= 0.95
    single = solve_ik(ur5e, T[0])
    assert single.success


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda r: solve_ik(r, np.eye(3)), armopt.InvalidInputError, "shape \\(4, 4\\)"),
        (lambda r: solve_ik(r, np.full((4, 4), np.nan)), armopt.InvalidInputError, "NaN"),
        (lambda r: solve_ik(r, np.diag([1.0, 1.0, -1.0, 1.0])), armopt.InvalidInputError, "reflection"),
        (lambda r: solve_ik(r, np.eye(4), frame="gripper"), armopt.UnknownNameError, "panda_hand"),
        (lambda r: solve_ik(r, np.eye(4), method="newton"), armopt.InvalidInputError, "method must be one of"),
        (lambda r: solve_ik(r, np.eye(4), q0=np.zeros(3)), armopt.InvalidInputError, "7 joint values"),
        (lambda r: solve_ik(r, np.eye(4), weights=[0] * 6), armopt.InvalidInputError, "not all zero"),
        (lambda r: solve_ik(r, np.eye(4), n_solutions=0), armopt.InvalidInputError, "n_solutions"),
        (lambda r: solve_batch(r, np.eye(4)), armopt.InvalidInputError, "\\(k, 4, 4\\)"),
        (lambda r: solve_batch(r, np.zeros((2, 4, 4))), armopt.InvalidInputError, "rigid"),
    ],
)
def test_bad_input_raises(panda, call, error, message):
    with pytest.raises(error, match=message):
        call(panda)


def test_compiled_residual_on_continuous_prismatic_chain_and_near_pi(rng):
    from test_robot import MIXED_URDF

    robot = armopt.Robot.from_urdf_string(MIXED_URDF, tip_link="c")
    for i in range(20):
        q = robot.random_configurations(1, rng)[0]
        T_goal = robot.fk(robot.random_configurations(1, rng)[0])
        if i % 2:  # a target rotated by ~π about some axis relative to the frame: the log's hard case
            axis = rng.normal(size=3)
            R = pin.exp3(axis / np.linalg.norm(axis) * (np.pi - 10.0 ** -rng.uniform(3, 9)))
            T_goal = robot.fk(q).copy()
            T_goal[:3, :3] = T_goal[:3, :3] @ R.T
        w = rng.uniform(0.2, 2.0, 6)
        problem = PoseProblem(robot, robot.frame_id(None), PoseTarget(T_goal, w), IKOptions())
        r, J, _, _ = problem.evaluate(q)
        rb, Jb = residual_and_jacobian(robot.fk(q[None]), robot.jacobian(q[None]), T_goal[None], w[None])
        np.testing.assert_allclose(r, rb[0], atol=1e-9)
        if i % 2 == 0:  # (at ~π the log is not differentiable)
            np.testing.assert_allclose(J, Jb[0], atol=1e-8)
    res = solve_ik(robot, robot.fk(robot.random_configurations(1, rng)[0]), weights=[1, 1, 1, 0, 0, 0])
    assert res.success and robot.within_limits(res.q)


def test_so3_log_is_exact_near_pi(rng):
    """acos of the trace alone loses half the digits near π (8e-6 rad at π − 1e-5); both logs agree
    with pinocchio's to 1e-12 there, compiled and numpy, and give exp(log R) = R."""
    from armopt import kernels
    from armopt.transforms import so3_log

    out = np.empty(3)
    for u in np.r_[rng.uniform(2, 12, 30), 16.0]:
        axis = rng.normal(size=3)
        R = pin.exp3(axis / np.linalg.norm(axis) * (np.pi - 10.0**-u))
        kernels.ik._log3(R, out)
        np.testing.assert_allclose(so3_log(R), out, atol=1e-12)
        np.testing.assert_allclose(pin.exp3(out), R, atol=1e-12)
        if u < 9:  # (nearer π, ω and −ω are both logs to within rounding)
            np.testing.assert_allclose(out, pin.log3(R), atol=1e-9)

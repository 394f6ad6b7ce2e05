import numpy as np
import pinocchio as pin
import pytest

import armopt
from armopt.timing import Payload, dynamics_model, effort_limits, inverse_dynamics, torque_limited
from armopt.timing.jerk import TimingError
from armopt.timing.torque import CHECKS_PER_PIECE, _Dynamics, _piece_states
from tests.toppra_reference import toppra_torque

pytest.importorskip("toppra")

NO_INERTIA = """<?xml version="1.0"?>
<robot name="bare">
  <link name="base"/><link name="l1"/><link name="l2"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" velocity="1" effort="10"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.5"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" velocity="1" effort="10"/></joint>
</robot>
"""


SLIDER = """<?xml version="1.0"?>
<robot name="slider">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0.05 0 0.1"/><mass value="3"/><inertia ixx="0.02" iyy="0.03" izz="0.01" ixy="0.001" ixz="0" iyz="0.002"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0 0.02 0.2"/><mass value="2"/><inertia ixx="0.01" iyy="0.01" izz="0.005" ixy="0" ixz="0.001" iyz="0"/></inertial></link>
  <link name="l3"><inertial><origin xyz="0.1 0 0"/><mass value="1"/><inertia ixx="0.004" iyy="0.002" izz="0.003" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1" effort="50"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/><origin xyz="0.1 0 0.3" rpy="0.3 0 0"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-0.5" upper="0.5" velocity="1" effort="100"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" velocity="1" effort="20"/></joint>
</robot>
"""


def _path(robot, seed=0, T=12):
    rng = np.random.default_rng(seed)
    u = np.linspace(0, 1, T)[:, None]
    W = 0.5 * sum(rng.normal(size=(1, robot.n)) * np.sin(np.pi * f * u + rng.uniform(0, 6, (1, robot.n))) for f in (1, 2))
    return np.clip(W, robot.lower, robot.upper)


def _dense_torque_ratio(robot, traj, payload=None) -> float:
    ts = np.arange(0.0, traj.duration, 1e-3)
    ts = np.sort(np.concatenate([ts, ts[:-1] + 5e-4, [traj.duration]]))  # 1 kHz and between
    return float(np.max(np.abs(inverse_dynamics(robot, traj, ts, payload)) / effort_limits(robot)))


def test_no_inertias_is_a_clear_error():
    robot = armopt.Robot.from_urdf_string(NO_INERTIA)
    with pytest.raises(armopt.RobotModelError, match="inertial"):
        torque_limited(robot, [[0, 0], [1, 1]], 1.0, 1.0)


def test_bundled_arms_have_published_masses_and_efforts(iiwa, ur5e):
    d = iiwa.model.createData()
    assert sum(i.mass for i in iiwa.model.inertias) == pytest.approx(5.0 + 5.76 + 6.35 + 3.5 * 3 + 1.8 + 1.2)  # link 0 sits on the universe
    np.testing.assert_allclose(effort_limits(iiwa), [320, 320, 176, 176, 110, 40, 40])
    np.testing.assert_allclose(effort_limits(ur5e), [150, 150, 150, 28, 28, 28])
    # the arm standing straight up needs almost no gravity torque (the CAD centres of mass sit a
    # fraction of a millimetre off the axes); tipped by 90° at joint 2 it needs a lot
    assert np.abs(pin.computeGeneralizedGravity(iiwa.model, d, np.zeros(7))).max() < 0.1
    assert abs(pin.computeGeneralizedGravity(iiwa.model, d, np.r_[0, np.pi / 2, 0, 0, 0, 0, 0])[1]) > 50


def test_rnea_is_mass_matrix_plus_bias_and_payload_adds_its_weight(iiwa):
    rng = np.random.default_rng(3)
    model = dynamics_model(iiwa)
    data = model.createData()
    dyn = _Dynamics(iiwa, model)
    for _ in range(3):
        q, v, a = rng.uniform(-1, 1, 7), rng.normal(size=7), rng.normal(size=7)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(dyn.rnea(q, v, a), M @ a + pin.nonLinearEffects(model, data, q, v), atol=1e-9)
        # 2 kg at the tip frame: gravity torque grows by J_posᵀ (m g ẑ)
        heavy = _Dynamics(iiwa, dynamics_model(iiwa, Payload(2.0)))
        J = iiwa.jacobian(q)[:3]
        np.testing.assert_allclose(heavy.gravity(q) - dyn.gravity(q), J.T @ np.array([0, 0, 2.0 * 9.81]), atol=1e-6)


@pytest.mark.parametrize("payload", [None, Payload(8.0, (0.0, 0.0, 0.05))])
def test_torque_limited_holds_effort_at_every_instant(iiwa, payload):
    W = _path(iiwa)
    v, a = iiwa.velocity_limits, iiwa.acceleration_limits * 5
    traj = torque_limited(iiwa, W, v, a, payload=payload)
    assert traj.max_violation(v, a) == 0.0
    assert _dense_torque_ratio(iiwa, traj, payload) <= 1.0
    np.testing.assert_allclose(traj.start, W[0], atol=1e-9)
    np.testing.assert_allclose(traj.end, W[-1], atol=1e-9)
    np.testing.assert_allclose(traj.sample(traj.duration)[1], 0.0, atol=1e-9)


def test_torque_limits_bind_and_cost_time(iiwa):
    W = _path(iiwa, seed=1)
    v, a = iiwa.velocity_limits, iiwa.acceleration_limits * 5
    free = torque_limited(iiwa, W, v, a)
    heavy = torque_limited(iiwa, W, v, a, payload=Payload(12.0, (0.0, 0.0, 0.1)))
    assert heavy.duration > free.duration
    assert _dense_torque_ratio(iiwa, heavy, Payload(12.0, (0.0, 0.0, 0.1))) > 0.95  # it runs at the limit somewhere


def test_close_to_toppra_reference_on_the_same_path(iiwa):
    W = _path(iiwa, seed=2)
    v, a = iiwa.velocity_limits, iiwa.acceleration_limits * 5
    payload = Payload(10.0, (0.0, 0.0, 0.1))
    traj = torque_limited(iiwa, W, v, a, payload=payload)
    optimal = toppra_torque(W, _Dynamics(iiwa, dynamics_model(iiwa, payload)), v, a, effort_limits(iiwa))
    assert traj.duration <= 1.05 * optimal.duration
    assert traj.duration >= 0.98 * optimal.duration  # TOPP-RA is (near) optimal on its grid


def test_gravity_beyond_effort_is_a_timing_error(iiwa):
    W = np.array([[0, 1.4, 0, 0, 0, 0, 0], [0.3, 1.4, 0, 0, 0, 0, 0]], dtype=float)
    with pytest.raises(TimingError):
        torque_limited(iiwa, W, payload=Payload(200.0))
    with pytest.raises(armopt.InvalidInputError, match="columns"):
        torque_limited(iiwa, np.zeros((2, 3)))
    with pytest.raises(armopt.InvalidInputError, match="payload.mass"):
        torque_limited(iiwa, W, payload=Payload(-1.0))


def test_planner_times_torque_limited(iiwa):
    from armopt.assets import scene_path

    p = armopt.load_problem(scene_path("table"))
    payload = Payload(3.0, (0.0, 0.0, 0.05))
    opts = armopt.PlanOptions(time_parameterization="torque_limited", payload=payload)
    r = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), opts)
    assert r.success and r.diagnostics.timing.startswith("torque_limited")
    assert r.trajectory.max_violation(p.robot.velocity_limits, p.robot.acceleration_limits) == 0.0
    assert _dense_torque_ratio(p.robot, r.trajectory, payload) <= 1.0
    bare = armopt.Robot.from_urdf_string(NO_INERTIA)
    with pytest.raises(armopt.RobotModelError, match="inertial"):
        armopt.plan(
            bare, armopt.Scene(), [0.0, 0.0], armopt.JointGoal([0.5, 0.5]), armopt.PlanOptions(time_parameterization="torque_limited")
        )


def test_compiled_rnea_equals_pinocchio(iiwa, ur5e):
    rng = np.random.default_rng(5)
    slider = armopt.Robot.from_urdf_string(SLIDER)  # a prismatic joint along an unaligned axis
    for robot in (iiwa, ur5e, slider):  # iiwa joint 4 is a revolute about −y: pinocchio's RevoluteUnaligned
        dyn = _Dynamics(robot, dynamics_model(robot, Payload(1.5, (0.02, -0.01, 0.05))))
        assert dyn.chain is not None
        Q, V, A = (rng.normal(size=(20, robot.n)) for _ in range(3))
        ref = np.array([pin.rnea(dyn.model, dyn.data, q, v, a) for q, v, a in zip(Q, V, A)])
        np.testing.assert_allclose(dyn.torques(Q, V, A), ref, atol=1e-10)


def test_compiled_path_terms_and_piece_checks_equal_pinocchio(iiwa):
    """The fused kernels (three RNEAs on one set of joint placements; torques at the check points of
    every piece) against the same quantities by pinocchio, state by state."""
    from armopt.timing.torque import geometric_path

    rng = np.random.default_rng(7)
    dyn = _Dynamics(iiwa, dynamics_model(iiwa, Payload(2.0, (0.0, 0.01, 0.04))))
    ref = _Dynamics(iiwa, dynamics_model(iiwa, Payload(2.0, (0.0, 0.01, 0.04))))
    ref.chain = None  # pinocchio's RNEA, one state at a time
    P, Ps, Pss = (rng.normal(size=(15, 7)) for _ in range(3))
    for got, want in zip(dyn.path_terms(P, Ps, Pss), ref.path_terms(P, Ps, Pss)):
        np.testing.assert_allclose(got, want, atol=1e-9)
    g, Mps, _ = dyn.path_terms(P, Ps, Pss)
    np.testing.assert_allclose(
        Mps,
        [pin.rnea(dyn.model, dyn.data, q, 0 * q, a) - pin.computeGeneralizedGravity(dyn.model, dyn.data, q) for q, a in zip(P, Ps)],
        atol=1e-9,
    )
    traj = geometric_path(np.cumsum(rng.normal(scale=0.3, size=(6, 7)), axis=0))
    limit = effort_limits(iiwa)
    q, qd, qdd = _piece_states(traj)  # CHECKS_PER_PIECE + 1 even points of every piece, in numpy
    want = np.max(np.abs(ref.torques(q, qd, qdd)) / limit, axis=1).reshape(len(traj.coefficients), -1).max(axis=1)
    fractions = np.arange(CHECKS_PER_PIECE + 1) / CHECKS_PER_PIECE
    got = dyn.piece_torque_ratios(traj.coefficients, np.diff(traj.breaks), limit, fractions)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # a ratio above 1 where the torque is above its limit: the check can fail
    assert np.max(dyn.piece_torque_ratios(traj.coefficients, np.diff(traj.breaks), limit * 1e-3, fractions)) > 1.0


def test_stage_interval_by_newton_equals_every_pair():
    """TOPP-RA's stage interval of x = ṡ²: where max_l (pl + ql x) ≤ min_k (pk + qk x), found by Newton
    from either end, against the intersection of every (lower, upper) pair's condition."""
    from armopt.timing.torque import _gap_root

    rng = np.random.default_rng(11)
    feasible = 0
    for _ in range(300):
        n_lo, n_up = rng.integers(1, 30, size=2)
        lines = np.zeros((4, 64))
        lines[0, :n_lo], lines[1, :n_lo] = rng.normal(size=n_lo) - 1.0, rng.normal(size=n_lo)
        lines[2, :n_up], lines[3, :n_up] = rng.normal(size=n_up) + 1.0, rng.normal(size=n_up)
        dq = lines[1, :n_lo, None] - lines[3, None, :n_up]
        dp = lines[2, None, :n_up] - lines[0, :n_lo, None]
        hi = min(10.0, np.min(dp[dq > 0] / dq[dq > 0], initial=np.inf))
        lo = max(-10.0, np.max(dp[dq < 0] / dq[dq < 0], initial=-np.inf))
        top, bottom = _gap_root(lines, n_lo, n_up, 10.0, -1.0), _gap_root(lines, n_lo, n_up, -10.0, 1.0)
        if hi >= lo:
            feasible += 1
            assert top == pytest.approx(hi, abs=1e-9) and bottom == pytest.approx(lo, abs=1e-9)
        else:
            assert np.isnan(top) or np.isnan(bottom) or top < bottom
    assert 30 < feasible < 300  # both kinds of stage were tried

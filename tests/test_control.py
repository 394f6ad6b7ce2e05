import json

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

import armopt
from armopt.control import TrackingGains, discretize, linearize, riccati_backward, simulate, tracking_gains
from armopt.timing import dynamics_model, inverse_dynamics, jerk_limited


def test_riccati_long_horizon_is_the_infinite_horizon_lqr():
    # double integrator, dt = 0.01: far from the end the finite-horizon gain is the DARE gain
    dt = 0.01
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Ad, Bd = discretize(A, B, dt)
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], atol=1e-14)
    np.testing.assert_allclose(Bd, [[dt * dt / 2], [dt]], atol=1e-14)
    Q, R = np.diag([10.0, 1.0]), np.array([[0.1]])
    N = 3000
    K = riccati_backward(np.repeat(Ad[None], N, 0), np.repeat(Bd[None], N, 0), Q, R, np.zeros((2, 2)))
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    K_inf = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    np.testing.assert_allclose(K[0], K_inf, rtol=1e-8)
    assert not np.allclose(K[-1], K_inf)  # the terminal cost is zero: the last gain differs
    # as dt → 0 with Q dt, R dt the discrete gain tends to the continuous one (CARE)
    Ad, Bd = discretize(A, B, 1e-4)
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q * 1e-4, R * 1e-4)
    Kd = np.linalg.solve(R * 1e-4 + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    Kc = np.linalg.solve(R, B.T @ scipy.linalg.solve_continuous_are(A, B, Q, R))
    np.testing.assert_allclose(Kd, Kc, rtol=1e-3)


def test_linearization_matches_finite_differences(iiwa):
    model = dynamics_model(iiwa)
    data = model.createData()
    rng = np.random.default_rng(0)
    q, v, tau = rng.uniform(-1, 1, 7), rng.normal(size=7), rng.normal(size=7) * 10
    A, B = linearize(model, data, q, v, tau)

    def f(x, u):
        return np.concatenate([x[7:], pin.aba(model, model.createData(), x[:7], x[7:], u)])

    x0, eps = np.concatenate([q, v]), 1e-6
    A_fd = np.column_stack([(f(x0 + eps * e, tau) - f(x0 - eps * e, tau)) / (2 * eps) for e in np.eye(14)])
    B_fd = np.column_stack([(f(x0, tau + eps * e) - f(x0, tau - eps * e)) / (2 * eps) for e in np.eye(7)])
    np.testing.assert_allclose(A, A_fd, atol=1e-5)
    np.testing.assert_allclose(B, B_fd, atol=1e-6)


@pytest.fixture(scope="module")
def reference(iiwa):
    W = np.array([iiwa.named_states["home"], iiwa.named_states["ready"], iiwa.named_states["side"]])
    return jerk_limited(W, iiwa.velocity_limits, iiwa.acceleration_limits)


def test_closed_loop_tracks_from_a_perturbed_start(iiwa, reference):
    n = iiwa.n
    gains = tracking_gains(iiwa, reference, np.r_[np.full(n, 1e4), np.full(n, 1e2)], 1.0)
    assert gains.K.shape == (len(gains.times), n, 2 * n) and gains.times[-1] == pytest.approx(reference.duration)
    q0 = reference.start + 0.05 * np.where(np.arange(n) % 2, 1.0, -1.0)
    _, Qc, _ = simulate(iiwa, reference, gains, q0=q0)
    _, Qo, _ = simulate(iiwa, reference, None, q0=q0)
    closed = np.linalg.norm(Qc[-1] - reference.end)
    open_ = np.linalg.norm(Qo[-1] - reference.end)
    assert np.isfinite(closed) and closed < 0.01
    assert not np.isfinite(open_) or closed <= 0.1 * open_
    # from the reference's own start, closed loop it stays on the reference throughout
    _, Qf, _ = simulate(iiwa, reference, gains)
    assert np.abs(Qf - reference.sample(np.arange(len(Qf)) * 1e-3)[0]).max() < 1e-3


def test_export_json_and_ros_with_efforts(iiwa, reference):
    gains = tracking_gains(iiwa, reference, 1e3, 1.0, dt=0.05)
    back = armopt.schema.load(TrackingGains, json.loads(json.dumps(armopt.schema.dump(gains), allow_nan=False)))
    np.testing.assert_allclose(back.K, gains.K)
    assert back.trajectory.duration == pytest.approx(reference.duration)
    msg = gains.to_joint_trajectory()
    assert msg["joint_names"] == iiwa.joint_names and len(msg["points"]) == len(gains.times)
    p = msg["points"][3]
    t = p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9
    np.testing.assert_allclose(p["effort"], inverse_dynamics(iiwa, reference, [t])[0], atol=1e-6)
    assert set(p) >= {"positions", "velocities", "accelerations", "effort"}
    # torque() is the control law: at the reference it is the feedforward
    q, qd, _ = reference.sample(t)
    np.testing.assert_allclose(gains.torque(iiwa, t, q, qd), p["effort"], atol=1e-6)


def test_bad_weights(iiwa, reference):
    with pytest.raises(armopt.InvalidInputError, match="R must be"):
        tracking_gains(iiwa, reference, 1.0, 0.0)
    with pytest.raises(armopt.InvalidInputError, match="Q"):
        tracking_gains(iiwa, reference, np.ones(3), 1.0)

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

import armopt
from armopt.timing import Sync, TimedTrajectory, cubic_spline, point_to_point, trapezoidal
from armopt.timing.spline import DEFAULT_SUBDIVISIONS

DEG = np.pi / 180


def _dense_within(traj: TimedTrajectory, vmax, amax, rtol=1e-9, dt=1e-3):
    t, q, qd, qdd = traj.resample(dt)
    assert np.all(np.abs(qd) <= np.asarray(vmax) * (1 + rtol) + 1e-12), "velocity limit exceeded"
    assert np.all(np.abs(qdd) <= np.asarray(amax) * (1 + rtol) + 1e-12), "acceleration limit exceeded"
    return t, q, qd, qdd


def test_trapezoid_closed_form():
    # D = 2, v = 1, a = 1: accelerate 1 s, cruise 1 s, brake 1 s.
    t = trapezoidal([0.0], [2.0], 1.0, 1.0)
    assert t.duration == pytest.approx(3.0)
    for time, q, v in ((0.5, 0.125, 0.5), (1.0, 0.5, 1.0), (1.5, 1.0, 1.0), (2.5, 1.875, 0.5), (3.0, 2.0, 0.0)):
        qq, vv, _ = t.sample(time)
        assert qq[0] == pytest.approx(q) and vv[0] == pytest.approx(v)
    np.testing.assert_allclose(t.peak_velocity(), [1.0])
    np.testing.assert_allclose(t.peak_acceleration(), [1.0])


def test_triangle_when_too_short_to_cruise():
    # D = 0.5 < v²/a = 1: triangle of duration 2 sqrt(D/a), peak velocity sqrt(D a).
    t = trapezoidal([1.0], [0.5], 1.0, 1.0)
    assert t.duration == pytest.approx(2 * np.sqrt(0.5))
    np.testing.assert_allclose(t.peak_velocity(), [np.sqrt(0.5)])
    assert t.sample(t.duration / 2)[0][0] == pytest.approx(0.75)


def test_three_joints_time_synchronized_to_the_slowest():
    # J1 0→30° at 6°/s, J2 0→60° at 5°/s, J3 0→90° at 8°/s, all at 1°/s².
    # By hand: J1 is a triangle (30 < 6²/1): 2·sqrt(30) = 10.954 s; J2: 60/5 + 5/1 = 17 s;
    # J3: 90/8 + 8/1 = 19.25 s. All three must end together at 19.25 s.
    v, a = np.array([6, 5, 8]) * DEG, np.full(3, DEG)
    hand = [2 * np.sqrt(30), 60 / 5 + 5, 90 / 8 + 8]
    np.testing.assert_allclose(armopt.timing.profile_duration(np.array([30, 60, 90]) * DEG, v, a), hand)
    t = trapezoidal([0, 0, 0], np.array([30, 60, 90]) * DEG, v, a)
    assert t.duration == pytest.approx(19.25)
    np.testing.assert_allclose(t.end, np.array([30, 60, 90]) * DEG, atol=1e-12)
    _, q, qd, _ = _dense_within(t, v, a)
    # Everyone is still moving just before the end and at rest at it.
    assert np.all(np.abs(t.sample(19.2)[1]) > 0)
    np.testing.assert_allclose(t.sample(19.25)[1], 0, atol=1e-12)
    # J3, the slowest, runs at its limits; J1 well below both; J2, stretched to 19.25 s, within them.
    assert t.peak_velocity()[2] == pytest.approx(v[2], rel=1e-9) and t.peak_acceleration()[2] == pytest.approx(a[2], rel=1e-9)
    assert t.peak_velocity()[0] < 0.6 * v[0] and t.peak_velocity()[1] <= v[1] * (1 + 1e-9)
    assert np.all(t.peak_acceleration()[:2] < 0.7 * a[:2])


def test_phase_synchronized_moves_stay_on_the_straight_segment():
    q0, q1 = np.zeros(3), np.array([30, 60, 90]) * DEG
    v, a = np.array([6, 5, 8]) * DEG, np.full(3, DEG)
    t = trapezoidal(q0, q1, v, a, sync=Sync.PHASE)
    # J2 limits the speed (5/60), J3 the acceleration (1/90): 1/(5/60) + (5/60)·90 = 19.5 s.
    assert t.duration == pytest.approx(19.5)
    _, q, _, _ = _dense_within(t, v, a)
    s = q[:, 2] / q1[2]
    np.testing.assert_allclose(q, s[:, None] * q1, atol=1e-12)


@pytest.mark.parametrize("sync", ["time", "phase"])
def test_random_trapezoids_stay_within_limits(sync, rng):
    for _ in range(20):
        q0, q1 = rng.uniform(-2, 2, size=(2, 7))
        v, a = rng.uniform(0.5, 3, 7), rng.uniform(0.5, 8, 7)
        t = trapezoidal(q0, q1, v, a, sync=sync)
        _, q, qd, _ = _dense_within(t, v, a)
        np.testing.assert_allclose(q[0], q0)
        np.testing.assert_allclose(q[-1], q1, atol=1e-9)
        np.testing.assert_allclose(qd[[0, -1]], 0, atol=1e-12)
        assert t.max_violation(v, a) <= 1e-9


def test_point_to_point_stops_at_every_waypoint(rng):
    W = rng.uniform(-1, 1, size=(5, 4))
    t = point_to_point(W, 1.0, 2.0)
    at_waypoints = 0
    for b in t.breaks:
        q, qd, _ = t.sample(b)
        if any(np.allclose(q, w) for w in W):
            at_waypoints += 1
            np.testing.assert_allclose(qd, 0, atol=1e-12)
    assert at_waypoints == len(W)  # every waypoint is a break, passed at rest
    _dense_within(t, 1.0, 2.0)


def _spline_paths(rng):
    u = np.linspace(0, 1, 50)[:, None]
    yield np.cumsum(rng.normal(scale=0.2, size=(50, 7)), axis=0)  # random walk
    yield sum(rng.normal(size=(1, 7)) * np.sin(np.pi * f * u + rng.uniform(0, 6, (1, 7))) for f in (1, 2, 3))


def test_cubic_spline_interpolates_is_c2_and_stays_within_limits(rng):
    v, a = np.linspace(1.5, 2.5, 7), np.linspace(3, 8, 7)
    for W in _spline_paths(rng):
        s = cubic_spline(W, v, a)
        q_knots, qd_knots, _ = s.sample(s.breaks)
        np.testing.assert_allclose(q_knots[::DEFAULT_SUBDIVISIONS], W, atol=1e-12)  # the waypoints are every s-th knot
        assert len(s.breaks) == DEFAULT_SUBDIVISIONS * (len(W) - 1) + 1
        np.testing.assert_allclose(qd_knots[[0, -1]], 0, atol=1e-12)
        # C²: left and right limits of q, q̇, q̈ agree at every interior knot.
        c, h = s.coefficients, np.diff(s.breaks)[:, None]
        left_q = c[:-1, 0] + c[:-1, 1] * h[:-1] + c[:-1, 2] * h[:-1] ** 2 + c[:-1, 3] * h[:-1] ** 3
        left_v = c[:-1, 1] + 2 * c[:-1, 2] * h[:-1] + 3 * c[:-1, 3] * h[:-1] ** 2
        left_a = 2 * c[:-1, 2] + 6 * c[:-1, 3] * h[:-1]
        np.testing.assert_allclose(left_q, c[1:, 0], atol=1e-9)
        np.testing.assert_allclose(left_v, c[1:, 1], atol=1e-9)
        np.testing.assert_allclose(left_a, 2 * c[1:, 2], atol=1e-7)
        _dense_within(s, v, a, dt=1e-3)
        # The exact peaks agree with dense sampling and touch a limit (no needless slack).
        _, _, qd, qdd = s.resample(1e-4)
        assert np.all(s.peak_velocity() >= np.abs(qd).max(axis=0) - 1e-12)
        assert np.all(s.peak_acceleration() >= np.abs(qdd).max(axis=0) - 1e-12)
        assert max(np.max(s.peak_velocity() / v), np.max(s.peak_acceleration() / a)) == pytest.approx(1.0, abs=1e-6)


def test_piece_peak_velocities_are_each_pieces_exact_peak(rng):
    """piece_peak_velocity: every piece's exact max |q̇| per joint (what the continuous check bounds
    each piece's motion by) is at least every dense sample on the piece and reached by one of them."""
    W = np.cumsum(rng.normal(0.0, 0.4, size=(7, 3)), axis=0)
    s = cubic_spline(W, np.full(3, 1.5), np.full(3, 3.0))
    peaks = s.piece_peak_velocity()
    assert peaks.shape == (len(s.breaks) - 1, 3)
    np.testing.assert_array_equal(peaks.max(axis=0), s.peak_velocity())
    for k in range(len(peaks)):
        _, qd, _ = s.sample(np.linspace(s.breaks[k], s.breaks[k + 1], 4001))
        dense = np.abs(qd).max(axis=0)
        assert np.all(peaks[k] >= dense - 1e-12)
        np.testing.assert_allclose(peaks[k], dense, rtol=1e-5, atol=1e-12)


def test_piece_ratios_equal_densely_sampled_peaks(rng):
    """The knot adjustment's per-piece ratios are the exact peaks, not bounds: dense sampling agrees."""
    from armopt.kernels.timing import piece_ratios, spline_coefficients

    v, a = np.linspace(1.5, 2.5, 7), np.linspace(3, 8, 7)
    for W in _spline_paths(rng):
        h = rng.uniform(0.05, 0.5, len(W) - 1)
        c = np.empty((len(h), 4, 7))
        spline_coefficients(W, h, c, np.zeros(W.shape, dtype=bool))
        # The pieces interpolate W, with zero end velocities, C² at the knots (against scipy's spline).
        ref = CubicSpline(np.concatenate([[0], np.cumsum(h)]), W, bc_type="clamped")
        np.testing.assert_allclose(c[:, ::-1].transpose(1, 0, 2), ref.c, rtol=1e-9, atol=1e-9)
        tau = np.linspace(0, 1, 4001)[None, :, None] * h[:, None, None]  # (K, S, 1)
        qd = c[:, None, 1] + 2 * c[:, None, 2] * tau + 3 * c[:, None, 3] * tau**2
        qdd = 2 * c[:, None, 2] + 6 * c[:, None, 3] * tau
        dense = np.maximum((np.abs(qd) / v).max(axis=(1, 2)), np.sqrt((np.abs(qdd) / a).max(axis=(1, 2))))
        ratios = np.empty(len(h))
        piece_ratios(c, h, v, a, np.full(7, np.inf), ratios)  # no jerk limit
        np.testing.assert_allclose(ratios, dense, rtol=1e-6)
        # With a jerk limit: jerk is constant on a piece, finite differences of the sampled q̈ agree.
        j = np.linspace(10.0, 30.0, 7)
        jerk = np.abs(np.diff(qdd, axis=1) / np.diff(tau, axis=1))
        piece_ratios(c, h, v, a, j, ratios)
        np.testing.assert_allclose(ratios, np.maximum(dense, np.cbrt((jerk / j).max(axis=(1, 2)))), rtol=1e-6)


def test_knot_adjustment_shortens_the_uniformly_scaled_spline(rng):
    W = next(iter(_spline_paths(rng)))
    plain = cubic_spline(W, 2.0, 5.0, iterations=0)
    tuned = cubic_spline(W, 2.0, 5.0)
    assert tuned.duration < plain.duration
    assert tuned.max_violation(2.0, 5.0) == 0.0


def test_zero_length_moves_and_repeated_waypoints():
    t = trapezoidal([0.5, 0.5], [0.5, 0.5], 1.0, 1.0)
    assert t.duration == 0.0
    q, qd, qdd = t.sample(0.3)
    np.testing.assert_allclose(q, [0.5, 0.5])
    np.testing.assert_allclose(qd, 0)
    s = cubic_spline([[0, 0], [0, 0], [1, 2], [1, 2], [1, 2], [0, 1]], 1.0, 1.0)
    np.testing.assert_allclose(s.sample(s.breaks[::DEFAULT_SUBDIVISIONS])[0], [[0, 0], [1, 2], [0, 1]], atol=1e-12)
    _dense_within(s, 1.0, 1.0)
    assert cubic_spline([[1.0, 2.0]] * 3, 1.0, 1.0).duration == 0.0
    # One joint still, the other moving.
    t = trapezoidal([0, 0], [0, 1], 1.0, 1.0)
    np.testing.assert_allclose(t.resample(0.01)[1][:, 0], 0)


@pytest.mark.parametrize(
    "vmax, amax, message",
    [
        (0.0, 1.0, "vmax must be > 0"),
        (1.0, -1.0, "amax must be > 0"),
        (float("nan"), 1.0, "NaN"),
        ([1.0, 1.0], 1.0, "shape \\(3,\\)"),
    ],
)
def test_bad_limits_raise(vmax, amax, message):
    with pytest.raises(armopt.InvalidInputError, match=message):
        trapezoidal([0, 0, 0], [1, 1, 1], vmax, amax)
    with pytest.raises(armopt.InvalidInputError, match=message):
        cubic_spline([[0, 0, 0], [1, 1, 1]], vmax, amax)


def test_bad_waypoints_and_sync():
    with pytest.raises(armopt.InvalidInputError, match="NaN"):
        cubic_spline([[0, 0], [np.nan, 1]], 1, 1)
    with pytest.raises(armopt.InvalidInputError, match="q1 must have shape"):
        trapezoidal([0, 0], [1, 1, 1], 1, 1)
    for kw, message in (({"subdivisions": 0}, "subdivisions must be an integer >= 1"), ({"iterations": 2.5}, "iterations must be")):
        with pytest.raises(armopt.InvalidInputError, match=message):
            cubic_spline([[0, 0], [1, 1]], 1, 1, **kw)
    with pytest.raises(armopt.InvalidInputError, match="sync must be one of"):
        trapezoidal([0], [1], 1, 1, sync="fast")


def test_ros_joint_trajectory_and_round_trip():
    t = cubic_spline([[0, 0], [1, 0.5], [0.2, 1.0]], 1.0, 2.0)
    msg = t.to_joint_trajectory(["a", "b"], dt=0.05)
    assert msg["joint_names"] == ["a", "b"]
    last = msg["points"][-1]
    assert last["time_from_start"]["sec"] + last["time_from_start"]["nanosec"] * 1e-9 == pytest.approx(t.duration, abs=1e-9)
    np.testing.assert_allclose(last["positions"], [0.2, 1.0], atol=1e-12)
    knots = t.to_joint_trajectory(["a", "b"], dt=None)
    assert len(knots["points"]) == len(t.breaks)
    again = armopt.schema.load(TimedTrajectory, armopt.schema.dump(t))
    np.testing.assert_allclose(again.sample(0.37)[0], t.sample(0.37)[0])
    with pytest.raises(armopt.InvalidInputError, match="2 joint names"):
        t.to_joint_trajectory(["a"])


def test_position_bounds_are_exact_and_catch_overshoot(rng):
    # Sharp turns make a cubic overshoot its knots; the exact bounds must contain every sample
    # and be attained (within sampling resolution).
    W = np.array([[0.0, 0.0], [1.0, 0.1], [1.05, 1.0], [0.0, 1.1], [0.0, 0.0]])
    s = cubic_spline(W, 2.0, 4.0)
    lo, hi = s.position_bounds()
    _, q, _, _ = s.resample(1e-4)
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    np.testing.assert_allclose(q.min(axis=0), lo, atol=1e-6)
    np.testing.assert_allclose(q.max(axis=0), hi, atol=1e-6)
    assert hi[0] > 1.05 + 1e-4  # it does overshoot the largest knot
    t = trapezoidal([0, 1], [2, -1], 1.0, 1.0)
    np.testing.assert_allclose(t.position_bounds(), ([0, -1], [2, 1]), atol=1e-12)


def test_pinned_knots_stop_the_joint_and_split_it_into_clamped_splines(rng):
    """A pinned knot's row is q̇ = 0: each side is then scipy's clamped spline on its own knots."""
    from armopt.kernels.timing import spline_coefficients

    W = rng.normal(size=(7, 3))
    h = rng.uniform(0.2, 1.0, 6)
    pinned = np.zeros(W.shape, dtype=bool)
    pinned[3, 1] = pinned[2, 2] = pinned[4, 2] = True
    c = np.empty((6, 4, 3))
    spline_coefficients(W, h, c, pinned)
    t = np.concatenate([[0], np.cumsum(h)])
    for j, cuts in ((0, [0, 6]), (1, [0, 3, 6]), (2, [0, 2, 4, 6])):
        for a, b in zip(cuts[:-1], cuts[1:]):
            ref = CubicSpline(t[a : b + 1], W[a : b + 1, j], bc_type="clamped")
            np.testing.assert_allclose(c[a:b, ::-1, j].T, ref.c, rtol=1e-9, atol=1e-9)


def test_position_limits_keep_a_spline_through_a_waypoint_on_its_limit_within_them(rng):
    """The optimizer's bounds leave waypoints on a joint limit; the plain spline overshoots them,
    the limited one stops that joint there, and stays within every limit, densely sampled."""
    lower, upper = np.array([-1.0, 0.0, -2.0]), np.array([1.0, 0.4, 2.0])
    W = np.array([[0.0, 0.1, 0.0], [0.6, 0.4, 0.5], [1.0, 0.38, 1.0], [0.2, 0.0, 1.5], [-0.5, 0.2, 0.3]])
    v, a = np.array([1.0, 0.1, 1.5]), np.array([2.0, 0.5, 3.0])
    lo, hi = cubic_spline(W, v, a).position_bounds()
    assert hi[1] > upper[1] + 1e-4 and hi[0] > upper[0] + 1e-4 and lo[1] < lower[1] - 1e-4  # the plain spline leaves them
    s = cubic_spline(W, v, a, position_limits=(lower, upper))
    t, q, _, _ = _dense_within(s, v, a)
    assert np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12)
    knots = s.breaks[::DEFAULT_SUBDIVISIONS]
    np.testing.assert_allclose(s.sample(knots)[0], W, atol=1e-12)
    qd = s.sample(knots)[1]
    assert abs(qd[1, 1]) < 1e-12 and abs(qd[2, 0]) < 1e-12 and abs(qd[3, 1]) < 1e-12  # stopped on its limits
    assert abs(qd[1, 0]) > 0.05 and abs(qd[2, 2]) > 0.05  # the other joints pass through


@pytest.mark.parametrize("timing", ["spline", "jerk_limited"])
def test_a_joint_whose_waypoints_pass_a_limit_is_held_to_its_extreme_waypoint(timing):
    """A goal within the planner's 1e-5 rad tolerance beyond a limit (MotionBenchMaker's Fetch rolls
    at ±π against ±3.14159): no timing can keep within the limit, but none may go further than the
    waypoints do. Both timings used to drop that side of the limit, and their motion then passed
    the limit by millimetres around the other waypoints on it."""
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    beyond = 1.0 + 3e-6
    W = np.array([[0.0, 0.0], [1.0, 0.3], [0.2, 0.6], [1.0, 0.2], [beyond, -0.4]])
    v, a = np.array([1.0, 1.0]), np.array([2.0, 2.0])
    assert cubic_spline(W, v, a).position_bounds()[1][0] > upper[0] + 1e-3  # the plain spline leaves it
    if timing == "spline":
        s = cubic_spline(W, v, a, position_limits=(lower, upper))
    else:
        s = armopt.timing.jerk_limited(W, v, a, np.full(2, 20.0), position_limits=(lower, upper))
    t = np.linspace(0.0, s.duration, 20001)
    q = s.sample(t)[0]
    assert q[:, 0].max() <= beyond + 1e-12 and q[:, 0].min() >= lower[0] - 1e-12
    assert np.all(np.abs(q[:, 1]) <= 1.0 + 1e-12)


def test_position_limits_on_random_paths_with_waypoints_on_the_limits(rng):
    overshot = 0
    for _ in range(30):
        n, T = 4, int(rng.integers(3, 12))
        lower, upper = -rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
        W = rng.uniform(lower, upper, (T, n))
        on = rng.random((T, n)) < 0.3
        W[on] = np.where(rng.random(on.sum()) < 0.5, lower[np.nonzero(on)[1]], upper[np.nonzero(on)[1]])
        v, a = rng.uniform(0.5, 2.0, n), rng.uniform(1.0, 5.0, n)
        lo, hi = cubic_spline(W, v, a).position_bounds()
        overshot += bool(np.any(lo < lower - 1e-6) or np.any(hi > upper + 1e-6))
        s = cubic_spline(W, v, a, position_limits=(lower, upper))
        lo, hi = s.position_bounds()
        assert np.all(lo >= lower - 1e-12) and np.all(hi <= upper + 1e-12)
        _, q, _, _ = _dense_within(s, v, a)
        assert np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12)
    assert overshot >= 20  # most plain splines through these leave the limits


@pytest.mark.parametrize(
    "limits, message",
    [
        ((1.0,), "must be \\(lower, upper\\)"),
        (([0.0, 1.0], [1.0, 0.0]), "lower limit must be a number <="),
        (([0.0] * 3, 1.0), "two arrays"),
    ],
)
def test_bad_position_limits_raise(limits, message):
    with pytest.raises(armopt.InvalidInputError, match=message):
        cubic_spline([[0.0, 0.0], [1.0, 1.0]], 1.0, 1.0, position_limits=limits)

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import armopt
from armopt.kernels.timing import s_curve
from armopt.timing import TimedTrajectory, default_jerk_limits, jerk_limited, point_to_point_jerk
from armopt.timing.jerk import DEFAULT_JERK_SCALE, corners

ruckig = pytest.importorskip("ruckig")


def _dense_within(traj: TimedTrajectory, v, a, j, rtol=1e-9):
    """Exact peaks, then 1 kHz samples and the jerk between them (finite differences of q̈)."""
    assert traj.max_violation(v, a, j) <= rtol * max(np.max(v), np.max(a), np.max(j))  # exact peaks, to rounding
    t, q, qd, qdd = traj.resample(1e-3)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))
    assert np.all(np.abs(qd) <= v * (1 + rtol) + 1e-12)
    assert np.all(np.abs(qdd) <= a * (1 + rtol) + 1e-12)
    assert np.all(np.abs(traj.sample_jerk(t)) <= j * (1 + rtol) + 1e-12)
    dt = np.diff(t)[:, None]
    assert np.all(np.abs(np.diff(qdd, axis=0)) <= j * dt * (1 + 1e-6) + 1e-9), "jerk between samples"


def _ruckig_duration(q0, q1, v, a, j) -> float:
    n = len(q0)
    inp = ruckig.InputParameter(n)
    inp.current_position, inp.target_position = list(q0), list(q1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(v), list(a), list(j)
    traj = ruckig.Trajectory(n)
    assert ruckig.Ruckig(n).calculate(inp, traj) in (ruckig.Result.Working, ruckig.Result.Finished)
    return traj.duration


@st.composite
def _problems(draw):
    n = draw(st.integers(1, 7))
    T = draw(st.integers(2, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    W = np.cumsum(rng.normal(scale=draw(st.floats(0.01, 1.0)), size=(T, n)), axis=0)
    v = rng.uniform(0.3, 3.0, n)
    a = rng.uniform(0.5, 20.0, n)
    j = a * rng.uniform(2.0, 100.0, n)
    return W, v, a, j


@settings(max_examples=40, deadline=None)
@given(_problems())
def test_random_paths_stay_within_every_limit_and_hit_every_waypoint(problem):
    W, v, a, j = problem
    traj = jerk_limited(W, v, a, j)
    _dense_within(traj, v, a, j)
    _, qd0, qdd0 = traj.sample(0.0)
    _, qd1, qdd1 = traj.sample(traj.duration)
    np.testing.assert_allclose(np.r_[qd0, qdd0, qd1, qdd1], 0.0, atol=1e-9)
    knots = traj.sample(traj.breaks)[0]
    for w in W:  # every waypoint is a knot
        assert np.min(np.max(np.abs(knots - w), axis=1)) < 1e-8
    np.testing.assert_allclose(traj.end, W[-1], atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 7), st.integers(0, 2**31))
def test_point_to_point_duration_equals_ruckig(n, seed):
    rng = np.random.default_rng(seed)
    q0, q1 = rng.normal(size=n), rng.normal(size=n)
    v, a = rng.uniform(0.3, 3.0, n), rng.uniform(0.5, 20.0, n)
    j = a * rng.uniform(2.0, 100.0, n)
    traj = point_to_point_jerk(q0, q1, v, a, j)
    assert traj.duration == pytest.approx(_ruckig_duration(q0, q1, v, a, j), rel=1e-9)
    _dense_within(traj, v, a, j)
    np.testing.assert_allclose(traj.end, q1, atol=1e-9)
    # jerk_limited on two waypoints is the same move
    assert jerk_limited(np.vstack([q0, q1]), v, a, j).duration == pytest.approx(traj.duration, rel=1e-12)


@pytest.mark.parametrize("V, A, J", [(1.0, 2.0, 10.0), (1.0, 2.0, 1.0), (0.1, 2.0, 10.0), (5.0, 0.5, 100.0), (2.0, 1.0, 0.5)])
def test_s_curve_closed_form_is_ruckig_time_optimal(V, A, J):
    durations, jerks = s_curve(V, A, J)
    assert durations.sum() == pytest.approx(_ruckig_duration([0.0], [1.0], [V], [A], [J]), rel=1e-9)
    # integrating the jerk phases lands at rest at 1
    s = sd = sdd = 0.0
    for h, jk in zip(durations, jerks):
        s, sd, sdd = s + h * (sd + h * (sdd / 2 + h * jk / 6)), sd + h * (sdd + h * jk / 2), sdd + h * jk
    assert (s, sd, sdd) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)


def test_smooth_path_does_not_stop_at_interior_waypoints():
    u = np.linspace(0, 1, 20)[:, None]
    W = np.hstack([np.sin(2 * u), np.cos(3 * u), u])
    v, a = np.full(3, 1.0), np.full(3, 4.0)
    assert len(corners(W, v, np.pi / 2)) == 0
    traj = jerk_limited(W, v, a)
    knots, speeds, _ = traj.sample(traj.breaks)
    for w in W[1:-1]:
        k = np.argmin(np.max(np.abs(knots - w), axis=1))
        assert np.linalg.norm(speeds[k]) > 0.1
    # ... and is far shorter than stopping at every waypoint
    assert traj.duration < 0.6 * jerk_limited(W, v, a, stop_at_waypoints=True).duration


def test_corner_stops_and_straight_segments_follow_the_polyline():
    W = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 0.1], [1.0, 1.0]])  # reverses at index 2
    v, a, j = np.ones(2), np.full(2, 3.0), np.full(2, 30.0)
    assert corners(W, v, np.pi / 2).tolist() == [2]  # the turn at index 3 is under 90°
    traj = jerk_limited(W, v, a, j)
    _dense_within(traj, v, a, j)
    knots, speeds, accs = traj.sample(traj.breaks)
    k = np.argmin(np.abs(knots - W[2]).max(axis=1))
    assert np.abs(speeds[k]).max() < 1e-9 and np.abs(accs[k]).max() < 1e-9
    exact = jerk_limited(W, v, a, j, stop_at_waypoints=True)
    _dense_within(exact, v, a, j)
    _, q, _, _ = exact.resample(1e-2)
    # every sample lies on one of the segments
    dist = []
    for p in q:
        best = np.inf
        for s0, s1 in zip(W[:-1], W[1:]):
            d = s1 - s0
            u = np.clip(np.dot(p - s0, d) / np.dot(d, d), 0, 1)
            best = min(best, np.linalg.norm(p - s0 - u * d))
        dist.append(best)
    assert max(dist) < 1e-9


def test_default_jerk_limits_and_errors():
    np.testing.assert_allclose(default_jerk_limits([1.0, 2.0]), [DEFAULT_JERK_SCALE, 2 * DEFAULT_JERK_SCALE])
    W = np.array([[0.0], [1.0], [0.5]])
    with pytest.raises(armopt.InvalidInputError, match="jmax"):
        jerk_limited(W, 1.0, 1.0, -1.0)
    with pytest.raises(armopt.InvalidInputError, match="corner_angle"):
        jerk_limited(W, 1.0, 1.0, corner_angle=4.0)
    with pytest.raises(armopt.InvalidInputError):
        jerk_limited([[0.0], [np.nan]], 1.0, 1.0)
    still = jerk_limited([[0.3, 0.2], [0.3, 0.2]], 1.0, 1.0)
    assert still.duration == 0.0 and np.allclose(still.end, [0.3, 0.2])


def test_planner_times_jerk_limited():
    from armopt.assets import scene_path
    from armopt.timing.jerk import default_jerk_limits as djl

    p = armopt.load_problem(scene_path("table"))
    r = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), armopt.PlanOptions(time_parameterization="jerk_limited"))
    assert r.success and r.diagnostics.timing.startswith("jerk_limited")
    v, a = p.robot.velocity_limits, p.robot.acceleration_limits
    _dense_within(r.trajectory, v, a, djl(a))
    assert armopt.CollisionChecker(p.robot, p.scene).check_trajectory(r.trajectory).collision_free
    with pytest.raises(armopt.InvalidInputError, match="jerk_limits"):
        armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), armopt.PlanOptions(jerk_limits=[1.0, 2.0]))


def test_position_limits_stop_the_motion_at_the_waypoint_it_would_pass_a_limit_near():
    """A waypoint on a joint limit (the optimizer's bounds leave many): the plain jerk-limited spline
    passes the limit; with the limits it stops there alone and keeps every limit, densely sampled."""
    lower, upper = np.array([-1.0, -0.1]), np.array([1.5, 0.4])
    u = np.linspace(0, 1, 7)
    W = np.column_stack([1.5 * u - 0.5, [0.0, 0.2, 0.35, 0.4, 0.2, 0.1, 0.0]])  # joint 1 on its upper limit at W[3]
    v, a = np.array([1.0, 0.5]), np.array([2.0, 1.0])
    j = default_jerk_limits(a)
    assert corners(W, v, np.pi / 2).size == 0  # no corner: the plain one does not stop inside
    lo, hi = jerk_limited(W, v, a, j).position_bounds()
    assert hi[1] > upper[1] + 1e-4 or hi[0] > upper[0] + 1e-4
    traj = jerk_limited(W, v, a, j, position_limits=(lower, upper))
    _dense_within(traj, v, a, j)
    _, q, _, _ = traj.resample(1e-4)
    assert np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12)
    lo, hi = traj.position_bounds()
    assert np.all(lo >= lower - 1e-12) and np.all(hi <= upper + 1e-12)
    knots, speeds, _ = traj.sample(traj.breaks)
    stops = {tuple(np.round(knots[i], 9) + 0.0) for i in np.nonzero(np.all(np.abs(speeds) < 1e-12, axis=1))[0]}
    assert stops == {tuple(W[0]), tuple(W[3]), tuple(W[-1])}, stops  # at the limit's waypoint alone
    with pytest.raises(armopt.InvalidInputError, match="position_limits"):
        jerk_limited(W, v, a, j, position_limits=(upper, lower))


def test_position_limits_on_a_long_path_fit_each_segment_a_few_times(monkeypatch):
    """10,000 waypoints (the /v1/timing maximum) touching their limits again and again: the parts
    that pass a limit are split all at once, round by round, so each segment is fitted a few times
    (splitting one stop at a time refitted the rest of the path each time: 39 s here, not 0.3 s)."""
    import armopt.timing.jerk as jerk

    u = np.linspace(0, 60, 10_000)
    W = np.clip(np.column_stack([np.sin(u), np.cos(0.7 * u)]), -0.95, 0.95)
    fitted = []
    real = jerk.jerk_parts
    monkeypatch.setattr(jerk, "jerk_parts", lambda Wx, cut, *a: fitted.append(int(cut[-1] - cut[0])) or real(Wx, cut, *a))
    traj = jerk_limited(W, 1.0, 2.0, position_limits=(-0.95, 0.95))
    assert sum(fitted) <= 4 * (len(W) - 1), sum(fitted)
    lo, hi = traj.position_bounds()
    assert np.all(lo >= -0.95 - 1e-12) and np.all(hi <= 0.95 + 1e-12)
    np.testing.assert_allclose(traj.sample(traj.duration)[0], W[-1], atol=1e-9)

from dataclasses import replace

import numpy as np
import pytest

import armopt
from armopt.assets import scene_path
from armopt.ik.target import pose_errors
from armopt.sco import SQPParameters
from tests.conftest import BENCH, need_bench, slider


def _assert_valid(result, problem, checker):
    assert result.success and result.status is armopt.PlanStatus.SUCCESS
    Q = result.waypoints
    np.testing.assert_allclose(Q[0], problem.start, atol=1e-6)
    assert np.all(problem.robot.within_limits(Q))
    assert checker.check_path(Q).collision_free
    traj = result.trajectory
    assert traj is not None and traj.duration > 0
    assert checker.check_trajectory(traj).collision_free
    r = problem.robot
    assert traj.max_violation(r.velocity_limits, r.acceleration_limits) <= 1e-9
    _, q, qd, _ = traj.resample(0.01)
    np.testing.assert_allclose(q[0], problem.start, atol=1e-9)
    np.testing.assert_allclose(qd[[0, -1]], 0.0, atol=1e-9)


@pytest.mark.parametrize("scene", ["table", "shelf", "ur5e_table"])
def test_bundled_arms_plan_in_the_example_scenes(scene):
    p = armopt.load_problem(scene_path(scene))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), checker=checker)
    _assert_valid(res, p, checker)
    np.testing.assert_allclose(res.waypoints[-1], p.goal_joints, atol=1e-3)
    assert res.diagnostics.path_length > np.linalg.norm(p.goal_joints - p.start)  # it had to go around


@pytest.mark.parametrize("name", ["bookshelf_small/0004", "cage/0007", "table_under_pick/0005", "box/0009"])
def test_bench_problems_joint_goal(dev_problem_files, name):
    p = armopt.load_problem(next(f for f in dev_problem_files if name in str(f)))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), checker=checker)
    _assert_valid(res, p, checker)
    np.testing.assert_allclose(res.waypoints[-1], p.goal_joints, atol=1e-3)


def test_bench_problem_pose_goal(dev_problem_files):
    p = armopt.load_problem(next(f for f in dev_problem_files if "table_pick/0006" in str(f)))
    g = p.goal_pose
    checker = armopt.CollisionChecker(p.robot, p.scene)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.PoseGoal(g.frame, g.position, g.quaternion_wxyz), checker=checker)
    _assert_valid(res, p, checker)
    T = armopt.pose_to_matrix(g.position, g.quaternion_wxyz)
    ep, er = pose_errors(p.robot.fk(res.waypoints[-1], g.frame), T)
    assert np.linalg.norm(ep) <= 0.005 and np.linalg.norm(er) <= 0.05


@pytest.mark.parametrize("more", [False, True])
def test_pose_goal_asks_for_more_ik_solutions_only_after_the_first_fails(dev_problem_files, monkeypatch, more):
    import armopt.planner as planner

    asked = []
    real = planner.solve_ik
    monkeypatch.setattr(planner, "solve_ik", lambda *a, **k: asked.append(k["n_solutions"]) or real(*a, **k))
    if more:  # the first initialization's motion is judged in collision: the planner must ask for more goals
        validate, calls = planner._validate, []

        def first_fails(*a, **k):
            calls.append(1)
            if len(calls) == 1:
                return planner.Validation(planner.PlanStatus.COLLISION, planner.PathCheck(False, min_distance=0.0))
            return validate(*a, **k)

        monkeypatch.setattr(planner, "_validate", first_fails)
    p = armopt.load_problem(next(f for f in dev_problem_files if "table_pick/0006" in str(f)))
    g = p.goal_pose
    checker = armopt.CollisionChecker(p.robot, p.scene)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.PoseGoal(g.frame, g.position, g.quaternion_wxyz), checker=checker)
    _assert_valid(res, p, checker)
    assert asked == ([1, armopt.PlanOptions().ik_solutions] if more else [1])
    assert (len(res.diagnostics.attempts) > 1) == more


def test_pose_goal_as_a_constraint_term(iiwa):
    p = armopt.load_problem(scene_path("table"))
    g = p.goal_pose
    opts = armopt.PlanOptions(pose_goal="constraint")
    checker = armopt.CollisionChecker(p.robot, p.scene)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.PoseGoal(g.frame, g.position, g.quaternion_wxyz), opts, checker=checker)
    _assert_valid(res, p, checker)
    ep, er = pose_errors(p.robot.fk(res.waypoints[-1], g.frame), armopt.pose_to_matrix(g.position, g.quaternion_wxyz))
    assert np.linalg.norm(ep) <= 0.005 and np.linalg.norm(er) <= 0.05


def test_goal_inside_an_obstacle_is_refused_not_faked(iiwa):
    scene = armopt.Scene()
    goal = iiwa.named_states["side"]
    scene.add_sphere("engulf", 0.12, position=iiwa.fk(goal)[:3, 3])
    res = armopt.plan(iiwa, scene, iiwa.named_states["ready"], armopt.JointGoal(goal))
    assert not res.success and res.status is armopt.PlanStatus.GOAL_IN_COLLISION
    assert "engulf" in res.message and res.trajectory is None


def test_impossible_motion_returns_failure_with_a_status():
    # A box that can only slide along x, and a wall across its way: start and goal are free, but
    # every motion between them crosses the wall.
    robot = slider()
    scene = armopt.Scene()
    scene.add_box("wall", (0.05, 2.0, 2.0), position=(0.0, 0.0, 0.0))
    res = armopt.plan(robot, scene, [-1.0], armopt.JointGoal([1.0]), armopt.PlanOptions(max_initializations=3))
    assert not res.success and res.status is armopt.PlanStatus.COLLISION
    assert res.trajectory is None and res.waypoints is not None
    inits = [a.init for a in res.diagnostics.attempts]
    assert inits == ["straight", "via1", "via2", "straight@16", "via1@16", "via2@16"], inits  # then no sampled path exists
    assert "closest approach" in res.message
    # Each attempt's time is all of it (optimizations, validations, repairs), not its last optimization's.
    spent, times = sum(a.time for a in res.diagnostics.attempts), res.diagnostics.times
    assert times["optimize"] + times["validate"] <= spent <= times["total"]


def test_optimizer_budget_too_small_never_reports_success(dev_problem_files, monkeypatch):
    import armopt.planner as planner

    p = armopt.load_problem(next(f for f in dev_problem_files if "bookshelf_thin/0001" in str(f)))
    opts = armopt.PlanOptions(max_initializations=1, sampled_initialization=False, sqp=armopt.sco.SQPParameters(max_iterations=1))
    monkeypatch.setattr(planner, "REPAIRS", 0)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), opts)
    assert not res.success and res.status is armopt.PlanStatus.COLLISION
    assert res.diagnostics.attempts and res.diagnostics.attempts[0].status is armopt.PlanStatus.COLLISION
    # Contact repairs (one QP each here) add the colliding configurations as waypoints; whatever
    # they reach is validated like any plan.
    monkeypatch.setattr(planner, "REPAIRS", 3)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), opts)
    assert "+repaired" in res.diagnostics.attempts[0].init
    if res.success:
        _assert_valid(res, p, armopt.CollisionChecker(p.robot, p.scene))
    else:
        assert res.status is armopt.PlanStatus.COLLISION


def test_start_problems_are_statuses(iiwa):
    scene = armopt.Scene()
    ready = iiwa.named_states["ready"]
    scene.add_sphere("on_tool", 0.1, position=iiwa.fk(ready)[:3, 3])
    res = armopt.plan(iiwa, scene, ready, armopt.JointGoal(iiwa.named_states["home"]))
    assert res.status is armopt.PlanStatus.START_IN_COLLISION and "on_tool" in res.message
    far = ready.copy()
    far[1] = 3.0
    res = armopt.plan(iiwa, armopt.Scene(), far, armopt.JointGoal(ready))
    assert res.status is armopt.PlanStatus.START_OUT_OF_LIMITS and "iiwa_joint_2" in res.message
    res = armopt.plan(iiwa, armopt.Scene(), ready, armopt.PoseGoal(None, [3.0, 0, 0.5]))
    assert res.status is armopt.PlanStatus.GOAL_UNREACHABLE


def test_live_progress_callback_sees_every_iterate(iiwa):
    p = armopt.load_problem(scene_path("table"))
    seen = []
    res = armopt.plan(
        p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), callback=lambda Q, rec: seen.append((Q.shape, rec.iteration))
    )
    assert res.success and all(shape == (armopt.PlanOptions().n_waypoints, 7) for shape, _ in seen)
    # Every QP solve but those that end a convexification (the model predicts no improvement) is seen, in order.
    iterations = [it for _, it in seen]
    assert iterations == sorted(set(iterations))
    d = res.diagnostics
    assert d.iterations - d.convexifications <= len(seen) <= d.iterations


def test_trapezoid_timing_follows_the_validated_polyline():
    p = armopt.load_problem(scene_path("table"))
    res = armopt.plan(
        p.robot,
        p.scene,
        p.start,
        armopt.JointGoal(p.goal_joints),
        armopt.PlanOptions(time_parameterization="trapezoid", velocity_scaling=0.5),
    )
    assert res.success and res.diagnostics.timing == "trapezoid"
    traj = res.trajectory
    assert traj.max_violation(0.5 * p.robot.velocity_limits, p.robot.acceleration_limits) <= 1e-9
    # Every waypoint is passed at rest.
    t_s, q_s, qd_s, _ = traj.resample(0.001)
    for q in res.waypoints:
        k = np.argmin(np.linalg.norm(q_s - q, axis=1))
        assert np.linalg.norm(q_s[k] - q) < 1e-3 and np.linalg.norm(qd_s[k]) < 1e-2  # there, and at rest
    # Between waypoints it stays on the straight segment: every sample is on some segment of the polyline.
    W = res.waypoints
    d = np.min(
        [
            np.linalg.norm(
                q_s
                - (
                    W[i]
                    + np.clip(((q_s - W[i]) @ (W[i + 1] - W[i])) / max((W[i + 1] - W[i]) @ (W[i + 1] - W[i]), 1e-18), 0, 1)[:, None]
                    * (W[i + 1] - W[i])
                ),
                axis=1,
            )
            for i in range(len(W) - 1)
        ],
        axis=0,
    )
    assert d.max() < 1e-9


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(start=np.zeros(3)), "7 joint values"),
        (dict(goal=armopt.JointGoal([0.0] * 6)), "7 joint values"),
        (dict(goal="home"), "JointGoal, an armopt.PoseGoal or a list of PoseGoals"),
        (dict(options=armopt.PlanOptions(n_waypoints=2)), "n_waypoints"),
        (dict(options=armopt.PlanOptions(n_waypoints=3000)), r"n_waypoints must be an integer in \[3, 256\]"),
        (dict(robot=None), "robot must be an armopt.Robot"),
        (dict(robot="iiwa14"), "robot must be an armopt.Robot"),
        (dict(options=armopt.PlanOptions(swept_substeps=0)), "swept_substeps"),
        (dict(options=armopt.PlanOptions(velocity_scaling=1.5)), "velocity_scaling"),
        (dict(options=armopt.PlanOptions(d_check=0.001)), "d_check"),
        (dict(goal=armopt.PoseGoal("nowhere", [0.5, 0, 0.5])), "unknown frame"),
        (
            dict(goal=armopt.PoseGoal("iiwa_tcp", [0.5, 0, 0.5], position_tolerance=(np.inf,) * 3, orientation_tolerance=(np.inf,) * 3)),
            "frees every axis",
        ),
        (dict(options=armopt.PlanOptions(sqp=SQPParameters(qp_solver="nosuch"))), "qp_solver must be 'piqp', 'osqp' or an installed"),
    ],
)
def test_bad_input_raises(iiwa, kwargs, message):
    args = dict(robot=iiwa, start=iiwa.named_states["ready"], goal=armopt.JointGoal(iiwa.named_states["side"]), options=None)
    args.update(kwargs)
    with pytest.raises(armopt.ArmoptError, match=message):
        armopt.plan(args["robot"], armopt.Scene(), args["start"], args["goal"], args["options"])


def test_rrt_connect_finds_a_path_whose_edges_keep_the_margin(dev_problem_files):
    from armopt.rrt import RRTOptions, rrt_connect

    p = armopt.load_problem(next(f for f in dev_problem_files if "bookshelf_tall/0001" in str(f)))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    assert checker.path_in_collision(np.vstack([p.start, p.goal_joints]))  # the straight line is blocked
    o = RRTOptions(time_limit=20.0)
    res = rrt_connect(checker, p.start, p.goal_joints, np.random.default_rng(0), o)
    assert res.path is not None and res.samples > 0 and res.edges > 0
    P = res.path
    np.testing.assert_allclose(P[[0, -1]], [p.start, p.goal_joints])
    for a, b in zip(P[:-1], P[1:]):
        m = int(np.ceil(np.max(np.abs(b - a)) / o.resolution))
        E = np.linspace(a, b, m + 1)
        assert np.all(checker.trajectory_distances(E, o.margin, swept=False).min_waypoint > o.margin)


def test_resample_keeps_the_vertices_and_adds_points_on_the_longer_segments():
    from armopt.rrt import resample

    P = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0]])
    R = resample(P, 6)
    assert len(R) == 6
    for v in P:
        assert np.min(np.linalg.norm(R - v, axis=1)) < 1e-12
    assert np.sum(R[:, 1] == 0.0) == 4  # of 3 points added, 2.25 -> 2 on the 3-long segment, 0.75 -> 1 on the other
    assert len(resample(P, 2)) == 3  # never fewer than its own vertices


@pytest.mark.parametrize("sampled_after", [None, 0.0])
def test_the_sampled_path_is_kept_as_it_is_when_optimizing_it_fails(dev_problem_files, monkeypatch, sampled_after):
    """With an optimizer that always returns the (colliding) straight line, the RRT path,
    validated by the exact check as it is, is the plan ("rrt (as sampled)"): after the lines, or
    before those left once ``SAMPLED_AFTER`` of the time limit has gone."""
    import armopt.planner as planner

    if sampled_after is not None:
        monkeypatch.setattr(planner, "SAMPLED_AFTER", sampled_after)

    def unchanged(run, Q0, q_goal):
        Q = np.linspace(Q0[0], Q0[-1], len(Q0))
        return planner.OptResult(Q, planner.OptStatus.CONVERGED, 1, 1, {}, {}, 0.0)

    from armopt.rrt import RRTOptions

    real_rrt = planner.rrt_connect
    fine = RRTOptions(resolution=0.005, margin=0.005, time_limit=30.0)  # fine enough for the exact check to pass
    monkeypatch.setattr(planner, "_optimize", unchanged)
    monkeypatch.setattr(planner, "RRT_TIME_LIMIT", 30.0)
    monkeypatch.setattr(planner, "rrt_connect", lambda *a, **k: real_rrt(*a, options=fine, **k))
    p = armopt.load_problem(next(f for f in dev_problem_files if "bookshelf_tall/0001" in str(f)))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    opts = armopt.PlanOptions(max_initializations=1, time_limit=60.0)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), opts, checker=checker)
    inits = [a.init.split("+")[0] for a in res.diagnostics.attempts]
    assert inits == (["straight", "straight@16"] if sampled_after is None else []) + ["rrt", "rrt (as sampled)"], inits
    assert all(a.status is armopt.PlanStatus.COLLISION for a in res.diagnostics.attempts[:-1])
    _assert_valid(res, p, checker)
    np.testing.assert_allclose(res.waypoints[-1], p.goal_joints, atol=1e-3)
    assert inits[-1] == "rrt (as sampled)" and res.diagnostics.attempts[-1].opt_status == "not_optimized"


@pytest.mark.parametrize("gap", [5e-5, 0.0])
def test_a_goal_closer_than_the_contact_tolerance_is_planned_to_with_half_its_gap(gap):
    """The slider's box (0.2 m, at x = 1 its face at 1.1) 0.05 mm from a wall: planned to, the motion
    validated with a 0.025 mm tolerance; touching it: refused."""
    robot = slider()
    scene = armopt.Scene()
    scene.add_box("wall", (0.1, 2.0, 2.0), position=(1.15 + gap, 0.0, 0.0))
    res = armopt.plan(robot, scene, [-1.0], armopt.JointGoal([1.0]))
    if gap == 0.0:
        assert res.status is armopt.PlanStatus.GOAL_IN_COLLISION and "touch or penetrate" in res.message
        return
    assert res.success, res.message
    assert "contact tolerance 0.0250 mm" in res.message
    checker = armopt.CollisionChecker(robot, scene)
    assert checker.in_collision(res.waypoints[-1])  # the default 0.1 mm tolerance calls the goal a contact
    assert checker.check_path(res.waypoints, tolerance=2.5e-5).collision_free
    assert checker.check_trajectory(res.trajectory, tolerance=2.5e-5).collision_free


@pytest.mark.parametrize("densify", [0, 2])
def test_spline_that_cuts_a_corner_is_refit_through_densified_waypoints(monkeypatch, densify):
    import armopt.planner as planner

    p = armopt.load_problem(scene_path("table"))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    real, calls = planner._smooth_check, []

    def first_cuts_a_corner(run, traj):  # the first spline is refused, as one that cuts a corner
        calls.append(len(traj.breaks))
        return None if len(calls) == 1 else real(run, traj)

    monkeypatch.setattr(planner, "_smooth_check", first_cuts_a_corner)
    monkeypatch.setattr(planner, "SPLINE_DENSIFY", densify)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), checker=checker)
    _assert_valid(res, p, checker)
    T = len(res.waypoints)
    if densify == 0:
        assert res.diagnostics.timing.startswith("trapezoid (the spline") and len(calls) == 1
        return
    assert res.diagnostics.timing == "spline" and len(calls) == 2
    # The second spline's knots are the waypoints and their midpoints (3 pieces per segment).
    s = armopt.timing.spline.DEFAULT_SUBDIVISIONS
    assert len(res.trajectory.breaks) == calls[1] == 2 * (T - 1) * s + 1
    Qd = armopt.tasks.densify(res.waypoints)
    np.testing.assert_allclose(res.trajectory.sample(res.trajectory.breaks[::s])[0], Qd, atol=1e-9)


def test_refined_waypoints_thread_a_gap_the_coarse_ones_do_not():
    """Fetch's bookshelf_small/0010: every line at 8 waypoints ends in the shelf; the straight line
    at 16 validates."""
    need_bench()
    p = armopt.load_problem(BENCH / "mbm" / "fetch_dev" / "bookshelf_small" / "0010.json")
    checker = armopt.CollisionChecker(p.robot, p.scene)
    coarse = armopt.PlanOptions(max_initializations=2, refine_waypoints=False, sampled_initialization=False)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), coarse, checker=checker)
    assert not res.success and [a.init.split("+")[0] for a in res.diagnostics.attempts] == ["straight", "via1"]
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), replace(coarse, refine_waypoints=True), checker=checker)
    assert res.success, res.message
    assert res.diagnostics.attempts[-1].init.split("+")[0].endswith("@16") and len(res.waypoints) >= 16
    _assert_valid(res, p, checker)


def test_a_plan_on_a_reused_checker_is_the_plan_on_a_fresh_one():
    """coal's functors keep warm-start state: plan() resets a checker it is given, so what the
    checker was asked before (other configurations, another plan) does not change the result."""
    need_bench()
    p = armopt.load_problem(BENCH / "mbm" / "fetch_dev" / "bookshelf_small" / "0003.json")
    goal = armopt.JointGoal(p.goal_joints)
    fresh = armopt.plan(p.robot, p.scene, p.start, goal)
    checker = armopt.CollisionChecker(p.robot, p.scene)
    rng = np.random.default_rng(0)
    Q = p.robot.lower + rng.random((6, p.robot.n)) * (p.robot.upper - p.robot.lower)
    first = checker.trajectory_distances(Q, 0.1)
    for _ in range(5):
        checker.trajectory_distances(p.robot.lower + rng.random((6, p.robot.n)) * (p.robot.upper - p.robot.lower), 0.1)
    checker.reset()
    np.testing.assert_array_equal(checker.trajectory_distances(Q, 0.1).discrete.distance, first.discrete.distance)
    reused = armopt.plan(p.robot, p.scene, p.start, goal, checker=checker)
    assert fresh.success and reused.success
    np.testing.assert_array_equal(reused.waypoints, fresh.waypoints)
    again = armopt.plan(p.robot, p.scene, p.start, goal, checker=checker)
    np.testing.assert_array_equal(again.waypoints, fresh.waypoints)


@pytest.mark.parametrize("method", ["spline", "jerk_limited"])
def test_a_plan_through_a_waypoint_on_a_limit_is_timed_smoothly_within_the_limits(method):
    """Fetch's table_under_pick/0004: its waypoints put the torso on its upper limit, which a plain
    spline (and the plain jerk-limited one) passes by 27 mm; the planner's timing stops the torso
    there instead of falling back to stops at every waypoint."""
    need_bench()
    p = armopt.load_problem(BENCH / "mbm" / "fetch_dev" / "table_under_pick" / "0004.json")
    robot = p.robot
    res = armopt.plan(robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), armopt.PlanOptions(time_parameterization=method))
    assert res.success and res.diagnostics.timing == method, res.diagnostics.timing
    v, a = robot.velocity_limits, robot.acceleration_limits
    plain = armopt.timing.cubic_spline(res.waypoints, v, a) if method == "spline" else armopt.timing.jerk_limited(res.waypoints, v, a)
    assert np.max(plain.position_bounds()[1] - robot.upper) > 0.01
    _, q, _, _ = res.trajectory.resample(1e-3)
    tol = armopt.planner.LIMIT_TOLERANCE
    assert np.all(q >= robot.lower - tol) and np.all(q <= robot.upper + tol)


def test_jerk_limited_timing_that_cuts_a_corner_is_refit_through_densified_waypoints(monkeypatch):
    """As the spline: a jerk-limited timing refused (as one cutting a corner) is fitted again
    through the waypoints and their midpoints before the motion stops at every waypoint; a refit
    that raises falls back to those stops, not to a failure."""
    import armopt.planner as planner

    p = armopt.load_problem(scene_path("table"))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    real, calls = planner._smooth_check, []

    def first_cuts_a_corner(run, traj):
        calls.append(traj)
        return None if len(calls) == 1 else real(run, traj)

    monkeypatch.setattr(planner, "_smooth_check", first_cuts_a_corner)
    opts = armopt.PlanOptions(time_parameterization="jerk_limited")
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), opts, checker=checker)
    _assert_valid(res, p, checker)
    assert res.diagnostics.timing == "jerk_limited" and len(calls) == 2
    Qd = armopt.tasks.densify(res.waypoints)  # the refit passes every midpoint too
    _, q_timed, _, _ = res.trajectory.resample(1e-3)
    assert all(np.min(np.max(np.abs(q_timed - q), axis=1)) < 1e-2 for q in Qd)

    real_jerk, stops = planner.jerk_limited, []

    def refit_raises(W, *a, stop_at_waypoints=False, **k):
        stops.append(stop_at_waypoints)
        if not stop_at_waypoints and len(stops) > 1:
            raise armopt.timing.TimingError("Ruckig refused a segment")
        return real_jerk(W, *a, stop_at_waypoints=stop_at_waypoints, **k)

    calls.clear()
    monkeypatch.setattr(planner, "jerk_limited", refit_raises)
    res = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), opts, checker=checker)
    assert res.success and stops == [False, False, True], stops
    assert res.diagnostics.timing.startswith("jerk_limited (stops at every waypoint")

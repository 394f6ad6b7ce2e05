"""Tasks: path constraints, linear motions, motion programs, per-axis goal tolerances."""

from __future__ import annotations

import numpy as np
import pytest

import armopt
from armopt.constraints import check_trajectory, interpolate_poses, quaternion_of, resolve
from armopt.ik.target import pose_errors
from armopt.sco import Layout, PathPoseTerm
from armopt.timing import cubic_spline

FRAME = "panda_grasptarget"
INF = np.inf


def _fd_errors(term, Q, t, h=1e-6):
    cols = []
    for e in np.eye(Q.shape[1]):
        Qp, Qm = Q.copy(), Q.copy()
        Qp[t] += h * e
        Qm[t] -= h * e
        cols.append((term.errors(Qp) - term.errors(Qm)) / (2 * h))
    return np.stack(cols, axis=-1)  # (W, C, n)


@pytest.mark.parametrize(
    "tol",
    [np.r_[INF, INF, INF, 0.1, 0.1, INF], np.r_[0.01, INF, 0.02, 0.1, 0.1, 0.1], np.r_[0.001, 0.001, 0.001, INF, INF, INF]],
)
def test_path_term_linearization_matches_finite_differences(panda, rng, tol):
    L = Layout(5, 7)
    Q = panda.random_configurations(5, rng)
    target = panda.fk(panda.random_configurations(1, rng)[0], FRAME)
    term = PathPoseTerm(L, panda, panda.frame_id(FRAME), target, tol, range(1, 5))
    rows = term.convex(Q)
    G = rows.G.toarray()
    C = int(np.isfinite(tol).sum())
    assert G.shape == (2 * 4 * C, 35)
    e = term.errors(Q)
    for k, t in enumerate(range(1, 5)):
        fd = _fd_errors(term, Q, t)[k]
        block = G[2 * k * C : 2 * (k + 1) * C, 7 * t : 7 * t + 7]
        np.testing.assert_allclose(block[0::2], fd, atol=1e-6)
        np.testing.assert_allclose(block[1::2], -fd, atol=1e-6)
        np.testing.assert_allclose(rows.g0[2 * k * C : 2 * (k + 1) * C : 2], e[k] - tol[np.isfinite(tol)])
    assert not np.any(G[:, :7]), "the start is fixed: no rows on it"


def test_line_targets_interpolate_position_and_slerp(panda, rng):
    T0, T1 = panda.fk(panda.random_configurations(2, rng), FRAME)
    T = interpolate_poses(T0, T1, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(T[0], T0, atol=1e-12)
    np.testing.assert_allclose(T[2], T1, atol=1e-9)
    ep0, er0 = pose_errors(T[1], T0)
    ep1, er1 = pose_errors(T[1], T1)
    assert np.linalg.norm(er0) == pytest.approx(np.linalg.norm(er1), abs=1e-9)  # halfway in angle
    np.testing.assert_allclose(T[1][:3, 3], (T0[:3, 3] + T1[:3, 3]) / 2)


@pytest.mark.parametrize("seed", range(6))
def test_dense_check_never_passes_a_violation_a_20khz_sampling_finds(panda, seed):
    """The bound between samples is what makes the check exact: a constraint just tighter than the
    worst error (found by brute force at 20 kHz) must fail, a 30 % looser one must be proven."""
    rng = np.random.default_rng(seed)
    q0 = panda.random_configurations(1, rng)[0]
    Q = np.clip(q0 + rng.normal(scale=0.3, size=(5, 7)), panda.lower, panda.upper)
    traj = cubic_spline(Q, panda.velocity_limits, panda.acceleration_limits)
    T0 = panda.fk(Q[0], FRAME)
    t = np.linspace(0, traj.duration, int(traj.duration * 20000) + 2)
    ep, er = pose_errors(panda.fk(traj.sample(t)[0], FRAME), T0)
    worst_roll_pitch = np.abs(er[:, :2]).max()
    worst_x = np.abs(ep[:, 0]).max()
    pos, quat = armopt.matrix_to_pose(T0)
    for factor, expect in ((0.97, False), (1.3, True)):
        c = [
            armopt.PoseConstraint(
                FRAME,
                pos,
                quat,
                position_tolerance=(worst_x * factor, INF, INF),
                orientation_tolerance=(worst_roll_pitch * factor,) * 2 + (INF,),
            )
        ]
        verdict = check_trajectory(panda, traj, resolve(panda, c, Q[0], None, None))
        assert verdict.satisfied is expect, (factor, verdict)


def _carry_case(panda):
    """A start and a goal with the grasp frame level (tool axis down), 0.8 rad of yaw apart, in free
    space; the joint-space line between them tilts the frame by 0.31 rad."""
    start = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
    goal = np.array([-1.307, 0.477, 2.338, -1.928, -0.337, 1.583, 1.08])
    return start, goal


def test_level_carry_holds_along_the_timed_motion(panda):
    start, goal = _carry_case(panda)
    q_level = quaternion_of(panda.fk(start, FRAME))
    c = armopt.PoseConstraint(FRAME, quaternion_wxyz=q_level, orientation_tolerance=(0.1, 0.1, INF))
    free = armopt.plan(panda, armopt.Scene(), start, armopt.JointGoal(goal))
    T_ref = panda.fk(start, FRAME)

    def worst(traj):
        _, Q, _, _ = traj.resample(0.001)
        return np.abs(pose_errors(panda.fk(Q, FRAME), T_ref)[1][:, :2]).max()

    assert free.success and worst(free.trajectory) > 0.1  # without the constraint the frame tilts
    res = armopt.plan(panda, armopt.Scene(), start, armopt.JointGoal(goal), constraints=[c])
    assert res.success, res.message
    assert worst(res.trajectory) <= 0.1


def test_constraint_the_start_violates_is_a_status(panda):
    start, goal = _carry_case(panda)
    tilted = armopt.transforms.matrix_to_quat_wxyz(panda.fk(goal + 0.5, FRAME)[:3, :3])
    c = armopt.PoseConstraint(FRAME, quaternion_wxyz=tilted, orientation_tolerance=(0.1, 0.1, INF))
    res = armopt.plan(panda, armopt.Scene(), start, armopt.JointGoal(goal), constraints=[c])
    assert not res.success and res.status is armopt.PlanStatus.CONSTRAINT_VIOLATED
    assert "start violates" in res.message


def _line_case(panda):
    q_goal = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785])
    T_goal = panda.fk(q_goal, FRAME)
    T_pre = T_goal.copy()
    T_pre[:3, 3] -= 0.10 * T_goal[:3, 2]  # 10 cm back along the tool axis
    start = armopt.solve_ik(panda, T_pre, FRAME, q0=q_goal).q
    return start, T_goal


def test_linear_motion_stays_within_a_millimetre_of_the_line(panda):
    start, T_goal = _line_case(panda)
    pos, quat = armopt.matrix_to_pose(T_goal)
    res = armopt.plan(panda, armopt.Scene(), start, armopt.PoseGoal(FRAME, pos, quat), constraints=[armopt.LinearMotion(FRAME, 0.001)])
    assert res.success, res.message
    _, Q, _, _ = res.trajectory.resample(0.0005)
    P = panda.fk(Q, FRAME)[:, :3, 3]
    p0, d = panda.fk(start, FRAME)[:3, 3], T_goal[:3, 3] - panda.fk(start, FRAME)[:3, 3]
    s = np.clip((P - p0) @ d / (d @ d), 0, 1)
    assert np.linalg.norm(P - (p0 + s[:, None] * d), axis=1).max() <= 0.001
    assert np.linalg.norm(P[-1] - T_goal[:3, 3]) < 0.005


def test_motion_program_approach_then_linear_then_retreat(panda):
    start, T_goal = _line_case(panda)
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    pos, quat = armopt.matrix_to_pose(T_goal)
    prog = armopt.plan_program(
        panda,
        armopt.Scene(),
        home,
        [
            armopt.JointGoal(start),
            armopt.Segment(armopt.PoseGoal(FRAME, pos, quat), constraints=(armopt.LinearMotion(FRAME),)),
            armopt.Segment(armopt.JointGoal(start), constraints=(armopt.LinearMotion(FRAME),)),
        ],
    )
    assert prog.success, prog.message
    assert len(prog.segments) == 3 and len(prog.stops) == 2
    traj = prog.trajectory
    np.testing.assert_allclose(traj.start, home, atol=1e-9)
    np.testing.assert_allclose(traj.end, start, atol=1e-6)
    for t in prog.stops:  # at rest between segments, positions continuous
        q_before, v_before, _ = traj.sample(t - 1e-9)
        q_after, v_after, _ = traj.sample(t + 1e-9)
        np.testing.assert_allclose(q_before, q_after, atol=1e-6)
        assert np.abs(v_before).max() < 1e-5 and np.abs(v_after).max() < 1e-5
    assert traj.max_violation(panda.velocity_limits, panda.acceleration_limits) <= 1e-9


def test_partial_goal_leaves_yaw_free(panda):
    q = np.array([0.3, -0.2, 0.1, -2.0, 0.2, 1.8, 0.5])
    T = panda.fk(q, FRAME)
    yaw = np.array([[np.cos(1.2), -np.sin(1.2), 0], [np.sin(1.2), np.cos(1.2), 0], [0, 0, 1]])
    T[:3, :3] = T[:3, :3] @ yaw  # 1.2 rad about the tool axis: a joint-7 limit may forbid it, the goal allows any yaw
    pos, quat = armopt.matrix_to_pose(T)
    goal = armopt.PoseGoal(FRAME, pos, quat, position_tolerance=(0.002, 0.002, 0.002), orientation_tolerance=(0.01, 0.01, INF))
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    res = armopt.plan(panda, armopt.Scene(), home, goal)
    assert res.success, res.message
    ep, er = pose_errors(panda.fk(res.waypoints[-1], FRAME), T)
    assert np.all(np.abs(ep) <= 0.002) and np.all(np.abs(er[:2]) <= 0.01)
    ik = armopt.solve_ik(panda, T, FRAME, q0=q, weights=[1, 1, 1, 1, 1, 0])
    assert ik.success
    ep, er = pose_errors(panda.fk(ik.q, FRAME), T)
    assert np.linalg.norm(ep) < 1e-3 and np.abs(er[:2]).max() < 1e-2


@pytest.mark.parametrize(
    "constraints, message",
    [
        ("level", "must be a list"),
        ([armopt.PoseConstraint(FRAME, orientation_tolerance=(0.1, 0.1, INF))], "needs a quaternion_wxyz"),
        ([armopt.PoseConstraint(FRAME, quaternion_wxyz=(1, 0, 0, 0))], "constrains nothing"),
        ([armopt.PoseConstraint(FRAME, quaternion_wxyz=(1, 0, 0, 0), orientation_tolerance=(0.1, -1, INF))], "3 positive numbers"),
        ([armopt.LinearMotion("panda_link3")], "must be the pose goal's frame"),
        ([3], "must be an armopt.PoseConstraint"),
    ],
)
def test_bad_constraints_raise(panda, constraints, message):
    start, goal = _carry_case(panda)
    with pytest.raises(armopt.InvalidInputError, match=message):
        armopt.plan(
            panda,
            armopt.Scene(),
            start,
            armopt.JointGoal(goal) if "pose goal" not in message else armopt.PoseGoal(FRAME, (0.5, 0, 0.5)),
            constraints=constraints,
        )


# ------------------------------------------------------------------ attached objects and margins
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])  # grasp frame level, tool axis down
FINGERS = ("panda_leftfinger", "panda_rightfinger")


def _box(touch=FINGERS, shape="box"):
    # 12 cm long along the tool axis, centred 4 cm below the grasp frame: it hangs out of the fingers.
    return armopt.AttachedObject("box", FRAME, shape, size=(0.04, 0.04, 0.12), position=(0, 0, 0.04), touch_links=touch)


def _box_corners(panda, Q):
    """World corners of the attached box at configurations Q (independent of the checker)."""
    T = panda.fk(Q, FRAME)
    c = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.10)])
    return np.einsum("kij,mj->kmi", T[:, :3, :3], c) + T[:, None, :3, 3]


def test_attached_object_collides_with_the_scene_where_the_robot_does_not(panda):
    tip = panda.fk(HOME, FRAME)[:3, 3]
    scene = armopt.Scene()
    scene.add_box("plate", (0.3, 0.3, 0.02), tip - [0, 0, 0.09])  # below the fingers, above the box's end
    assert not armopt.CollisionChecker(panda, scene).in_collision(HOME)
    res = armopt.plan(panda, scene, HOME, armopt.JointGoal(HOME + 0.1), attached=[_box()])
    assert res.status is armopt.PlanStatus.START_IN_COLLISION and "box–plate" in res.message


def test_touch_links_may_touch_the_object_and_other_links_may_not(panda):
    def wide(touch):  # 16 cm across the fingers' closing axis: it reaches into both fingers
        return armopt.AttachedObject("wide", FRAME, "box", size=(0.03, 0.16, 0.03), touch_links=touch)

    view = armopt.attached.robot_with(panda, [wide(FINGERS)])
    assert not armopt.CollisionChecker(view, armopt.Scene()).in_collision(HOME)  # the fingers hold it
    untouchable = armopt.attached.robot_with(panda, [wide(())])
    c = armopt.CollisionChecker(untouchable, armopt.Scene())
    assert c.in_collision(HOME) and ("panda_leftfinger", "wide") in c.self_pairs
    allowed = armopt.attached.robot_with(panda, [wide(())], allowed_contacts=[("wide", "panda_leftfinger"), ("wide", "panda_rightfinger")])
    assert not armopt.CollisionChecker(allowed, armopt.Scene()).in_collision(HOME)
    from armopt.collision.robot_geometry import collision_bodies

    assert "wide" in {c.link for c in collision_bodies(view)} and "wide" not in {c.link for c in collision_bodies(panda)}


def test_plan_with_an_attached_box_keeps_the_box_off_an_obstacle_the_bare_robot_passes(panda):
    goal = HOME.copy()
    goal[0] += 1.2  # swing about the base
    mid = panda.fk((HOME + goal) / 2, FRAME)[:3, 3]
    scene = armopt.Scene()
    scene.add_box("post", (0.05, 0.05, 0.06), mid - [0, 0, 0.12])  # under the hand's arc, in the box's
    bare = armopt.plan(panda, scene, HOME, armopt.JointGoal(goal))
    assert bare.success
    assert _box_hits(panda, scene["post"], bare.trajectory)  # the straight swing would drag the box through it
    res = armopt.plan(panda, scene, HOME, armopt.JointGoal(goal), attached=[_box()])
    assert res.success, res.message
    assert not _box_hits(panda, scene["post"], res.trajectory)


def _box_hits(panda, post, traj) -> bool:
    """Exact box–box test (coal) of the attached box against the post at 2 kHz."""
    import coal

    t = np.linspace(0, traj.duration, int(traj.duration * 2000) + 2)
    T = panda.fk(traj.sample(t)[0], FRAME)
    T_box = T @ armopt.pose_to_matrix((0, 0, 0.04))
    g, h = coal.Box(0.04, 0.04, 0.12), coal.Box(*post.size)
    tf_post = coal.Transform3s(post.T_world_obstacle[:3, :3], post.T_world_obstacle[:3, 3])
    req = coal.CollisionRequest()
    return any(coal.collide(g, coal.Transform3s(Tb[:3, :3], Tb[:3, 3]), h, tf_post, req, coal.CollisionResult()) for Tb in T_box)


def test_link_and_obstacle_padding_keep_their_margins(panda):
    tip = panda.fk(HOME, "panda_hand")[:3, 3]
    scene = armopt.Scene()
    scene.add_sphere("ball", 0.03, tip + [0.0, 0.17, 0.0])
    checker = armopt.CollisionChecker(panda, scene)
    c = checker.distances(HOME, 0.2)
    k = int(np.argmin(c.distance))
    gap, near = float(c.distance[k]), checker.link_names[c.link[k]]
    assert 0.01 < gap < 0.06, gap
    padded = armopt.attached.robot_with(panda, link_padding={near: gap + 0.01})
    assert armopt.CollisionChecker(padded, scene).in_collision(HOME)
    assert not armopt.CollisionChecker(armopt.attached.robot_with(panda, link_padding={near: gap - 0.01}), scene).in_collision(HOME)
    res = armopt.plan(panda, scene, HOME, armopt.JointGoal(HOME + 0.1), armopt.PlanOptions(link_padding={near: gap + 0.01}))
    assert res.status is armopt.PlanStatus.START_IN_COLLISION
    # The meshes' gap (the pieces' is a lower bound on it).
    exact = min(checker.exact_clearance(HOME, checker.link_names[l], "ball") for l in set(c.link.tolist()))
    scene.add_sphere("ball", 0.03, tip + [0.0, 0.17, 0.0], replace=True, padding=exact - 0.005)
    assert not armopt.CollisionChecker(panda, scene).in_collision(HOME)
    scene.add_sphere("ball", 0.03, tip + [0.0, 0.17, 0.0], replace=True, padding=exact + 0.005)
    assert armopt.CollisionChecker(panda, scene).in_collision(HOME)
    assert scene["ball"].spec().padding == pytest.approx(exact + 0.005)
    assert armopt.Scene.from_obstacles([scene["ball"].spec()])["ball"].padding == pytest.approx(exact + 0.005)
    assert armopt.Scene.from_obstacles(scene.to_obstacles())["ball"].padding == pytest.approx(exact + 0.005)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"attached": [_box(shape="cone")]}, "shape must be one of"),
        ({"attached": [armopt.AttachedObject("box", "nowhere", "sphere", radius=0.1)]}, "unknown link 'nowhere'"),
        ({"attached": [armopt.AttachedObject("panda_hand", FRAME, "sphere", radius=0.1)]}, "already a link"),
        ({"attached": [armopt.AttachedObject("b", FRAME, "box", size=(0.1, -1, 0.1))]}, "size"),
        ({"allowed_contacts": [("panda_hand", "ghost")]}, "unknown link or attached object 'ghost'"),
        ({"options": armopt.PlanOptions(link_padding={"panda_hand": -0.1})}, "link_padding"),
    ],
)
def test_bad_attachments_raise(panda, kwargs, message):
    opts = kwargs.pop("options", None)
    with pytest.raises(armopt.ArmoptError, match=message):
        armopt.plan(panda, armopt.Scene(), HOME, armopt.JointGoal(HOME + 0.1), opts, **kwargs)


def test_readme_tasks_example_runs_as_written(capsys):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "armopt.PoseConstraint" in b]
    exec(compile(block, "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("True success") and out[1].startswith("True")

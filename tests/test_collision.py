import json

import coal
import numpy as np
import pytest
from scipy.spatial import ConvexHull

import armopt
from armopt.collision.broad_phase import point_distances
from armopt.collision.geometry import coal_convex
from armopt.collision.obstacles import coal_shape
from tests.conftest import BENCH, need_bench, slider


# ----------------------------------------------------------------------------- closed forms
def test_box_sphere_and_box_box_distances_have_closed_forms():
    robot = slider((0.2, 0.2, 0.2))  # half side 0.1, centre at (x, 0, 0)
    scene = armopt.Scene()
    scene.add_sphere("ball", 0.1, position=(1.0, 0.0, 0.0))
    checker = armopt.CollisionChecker(robot, scene, max_distance=5.0)
    for x in (0.0, 0.3, 0.75, 0.85):
        assert checker.min_distance([x]) == pytest.approx(1.0 - x - 0.2, abs=1e-6)
    # Off-axis: nearest feature is the box's corner edge.
    scene.remove("ball")
    scene.add_sphere("ball", 0.05, position=(0.5, 0.5, 0.0))
    expected = np.hypot(0.4, 0.4) - 0.05
    assert checker.min_distance([0.0]) == pytest.approx(expected, abs=1e-6)
    # Box–box, separated and penetrating (depth = overlap along x).
    scene.clear()
    scene.add_box("wall", (0.1, 1.0, 1.0), position=(1.0, 0.0, 0.0))
    assert checker.min_distance([0.0]) == pytest.approx(0.85, abs=1e-6)
    # Box [0.8, 1.0] in wall [0.95, 1.05]: the shortest way out is 0.05 back along -x.
    assert checker.min_distance([0.9]) == pytest.approx(-0.05, abs=1e-6)
    assert checker.in_collision([0.9]) and not checker.in_collision([0.5])


def test_witness_points_and_normal_point_away_from_the_obstacle():
    robot = slider((0.2, 0.2, 0.2))
    scene = armopt.Scene()
    scene.add_box("wall", (0.1, 1.0, 1.0), position=(1.0, 0.0, 0.0))
    checker = armopt.CollisionChecker(robot, scene, max_distance=2.0)
    c = checker.distances([0.2])
    assert len(c) == 1 and not c.other_is_link[0]
    assert c.distance[0] == pytest.approx(0.65, abs=1e-6)
    assert c.point[0, 0] == pytest.approx(0.3, abs=1e-6) and c.other_point[0, 0] == pytest.approx(0.95, abs=1e-6)
    np.testing.assert_allclose(c.normal[0], [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(c.other_point[0] - c.point[0], -c.distance[0] * c.normal[0], atol=1e-6)


def test_sphere_link_is_conservative_within_its_polytope_error():
    text = """<robot name="ball"><link name="w"/><link name="b"><collision><geometry><sphere radius="0.1"/></geometry></collision></link>
    <joint name="x" type="prismatic"><parent link="w"/><child link="b"/><axis xyz="1 0 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint></robot>"""
    robot = armopt.Robot.from_urdf_string(text)
    scene = armopt.Scene()
    scene.add_sphere("s", 0.2, position=(0.0, 1.0, 0.0))
    checker = armopt.CollisionChecker(robot, scene, max_distance=5.0)
    for x in (-0.5, 0.0, 0.3):
        exact = np.hypot(x, 1.0) - 0.3
        d = checker.min_distance([x])
        assert exact - 0.1 * 0.03 <= d <= exact + 1e-9  # circumscribed polytope: never optimistic


def test_obstacle_broad_phase_is_exact_for_every_primitive(rng):
    robot = slider()
    scene = armopt.Scene()
    scene.add_box("box", (0.3, 0.2, 0.5), (0.1, 0.2, 0.3), (0.9, 0.1, 0.3, 0.3))
    scene.add_sphere("sphere", 0.15, (-0.4, 0.1, 0.0))
    scene.add_cylinder("cyl", 0.1, 0.4, (0.3, -0.5, 0.1), (0.8, 0.6, 0.0, 0.0))
    scene.add_capsule("cap", 0.05, 0.3, (-0.2, -0.3, 0.4), (0.7, 0.0, 0.7, 0.14))
    checker = armopt.CollisionChecker(robot, scene)
    P = rng.uniform(-1, 1, size=(200, 3))
    sd = point_distances(checker.obstacles, P)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for j, ob in enumerate(scene):
        shape = coal_shape(ob)
        tf = coal.Transform3s(ob.T_world_obstacle[:3, :3], ob.T_world_obstacle[:3, 3])
        for i, p in enumerate(P[:50]):
            res.clear()
            d = coal.distance(coal.Sphere(1e-9), coal.Transform3s(np.eye(3), p), shape, tf, req, res)
            assert sd[i, j] == pytest.approx(d, abs=1e-6), (ob.name, p)


# ----------------------------------------------------------------------------- swept and continuous
def test_swept_check_catches_what_discrete_waypoints_miss():
    robot = slider((0.2, 0.2, 0.2))
    scene = armopt.Scene()
    scene.add_box("thin_wall", (0.02, 1.0, 1.0), position=(0.0, 0.0, 0.0))
    checker = armopt.CollisionChecker(robot, scene, max_distance=0.1)
    q0, q1 = np.array([-1.0]), np.array([1.0])
    assert not checker.in_collision(q0) and not checker.in_collision(q1)
    assert checker.segment_in_collision(q0, q1)
    td = checker.trajectory_distances(np.vstack([q0, q1]))
    assert np.all(td.min_waypoint > 0.1) or np.all(np.isinf(td.min_waypoint))  # waypoints look fine
    assert len(td.swept) == 1 and td.swept.distance[0] < -0.5  # the swept hull does not
    assert 0.0 <= td.swept.alpha[0] <= 1.0
    check = checker.check_path(np.vstack([q0, q1]))
    assert not check.collision_free and check.segment == 0 and check.bodies == ("carriage", "thin_wall")
    assert 0.3 < check.fraction < 0.5  # the box (half side 0.1) meets the wall at x = -0.11


def test_substeps_catch_the_arc_that_the_two_pose_hull_misses(panda):
    """Joint 1 swings the hand along an arc that bulges ~8 cm past the chord between its end poses;
    a ball there is missed by the hull of the two poses and caught by the two half-segment hulls."""
    q0, q1 = panda.named_states["ready"].copy(), panda.named_states["ready"].copy()
    q0[0], q1[0] = -0.7, 0.7
    hand = panda.fk((q0 + q1) / 2, "panda_hand")[:3, 3]
    outward = np.array([hand[0], hand[1], 0.0]) / np.linalg.norm(hand[:2])
    scene = armopt.Scene()
    scene.add_sphere("ball", 0.03, position=hand + 0.06 * outward)
    checker = armopt.CollisionChecker(panda, scene)
    Q = np.vstack([q0, q1])
    assert checker.min_distance(q0) > 0.01 and checker.min_distance(q1) > 0.01
    assert min(checker.min_distance(q0 + u * (q1 - q0)) for u in np.linspace(0, 1, 101)) < 0  # it does collide
    one = checker.trajectory_distances(Q, 1.0, substeps=1).swept
    two = checker.trajectory_distances(Q, 1.0, substeps=2).swept
    assert one.distance.min() > 0.01  # the chord hull is clear of the ball
    assert two.distance.min() < 0
    hit = np.argmin(two.distance)
    assert (two.segment[hit], two.u0[hit], two.u1[hit]) in ((0, 0.0, 0.5), (0, 0.5, 1.0))
    assert not checker.check_path(Q).collision_free


def test_swept_hull_distance_is_conservative_and_close(panda, rng):
    scene = armopt.Scene()
    scene.add_box("block", (0.3, 0.3, 0.3), position=(0.5, 0.0, 0.5))
    checker = armopt.CollisionChecker(panda, scene, max_distance=10.0)
    box = coal.Box(0.3, 0.3, 0.3)
    tf = coal.Transform3s(np.eye(3), np.array([0.5, 0.0, 0.5]))
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for _ in range(10):
        q0 = panda.random_configurations(1, rng)[0]
        q1 = np.clip(q0 + rng.normal(scale=0.2, size=7), panda.lower, panda.upper)
        T = checker.link_poses(np.vstack([q0, q1]))
        td = checker.trajectory_distances(np.vstack([q0, q1]))
        assert len(td.swept) > 0
        for k in range(len(td.swept)):
            l = td.swept.link[k]
            V = checker.model.vertices[l]
            pts = np.vstack([V @ T[i, l, :3, :3].T + T[i, l, :3, 3] for i in (0, 1)])
            hull = ConvexHull(pts)
            res.clear()
            exact = coal.distance(coal_convex(pts[hull.vertices], _remap(hull)), coal.Transform3s(), box, tf, req, res)
            margin = checker.model.reduced_margin[l]
            assert td.swept.distance[k] <= exact + 1e-6
            assert td.swept.distance[k] >= exact - margin - 1e-6


def _remap(hull):
    index = {int(v): i for i, v in enumerate(hull.vertices)}
    return [[index[int(i)] for i in s] for s in hull.simplices]


def test_stationary_segment_swept_equals_discrete_up_to_margin(panda, rng):
    scene = armopt.Scene()
    scene.add_sphere("ball", 0.1, position=(0.4, 0.2, 0.4))
    checker = armopt.CollisionChecker(panda, scene, max_distance=10.0, self_collision=False)
    q = panda.random_configurations(1, rng)[0]
    td = checker.trajectory_distances(np.vstack([q, q]))
    assert len(td.swept) > 0
    for k in range(len(td.swept)):
        l = td.swept.link[k]
        disc = td.discrete.distance[(td.discrete.waypoint == 0) & (td.discrete.link == l)][0]
        assert disc - checker.model.reduced_margin[l] - 1e-6 <= td.swept.distance[k] <= disc + 1e-6


def test_continuous_check_never_misses_a_collision_found_at_1mm_steps(dev_problem_files, rng):
    """Exact continuous check vs. a discrete check every ≤ 1 mm of end-effector travel."""
    files = [dev_problem_files[i] for i in (3, 17, 25, 38, 44, 57, 66)]
    outcomes = []
    for f in files:
        problem = armopt.load_problem(f)
        robot, checker = problem.robot, armopt.CollisionChecker(problem.robot, problem.scene)
        for _ in range(3):
            q0 = problem.start if rng.random() < 0.5 else problem.goal_joints
            q1 = np.clip(q0 + rng.normal(scale=0.25, size=robot.n), robot.lower, robot.upper)
            ee = robot.fk(np.linspace(q0, q1, 50))[:, :3, 3]
            travel = np.sum(np.linalg.norm(np.diff(ee, axis=0), axis=1))
            # The fastest link point moves at most `lever` per radian: sample every 1 mm of *that*.
            steps = int(max(2, np.ceil(travel / 1e-3)))
            samples = np.linspace(q0, q1, steps + 1)
            dense_hit = any(checker.in_collision(q) for q in samples)
            exact = checker.check_path(np.vstack([q0, q1]))
            outcomes.append(dense_hit)
            if dense_hit:
                assert not exact.collision_free, f"{problem.id}: continuous check missed a collision"
            if exact.collision_free:
                assert not dense_hit
                assert exact.min_distance > 1e-4  # it never calls free a motion where it saw a contact
    # The motions exercised both verdicts (a set where nothing collides would assert nothing).
    assert 3 <= sum(outcomes) <= len(outcomes) - 3, outcomes


def test_advancement_motion_bound_holds_for_every_hull_vertex(panda, rng):
    """The continuous check's motion bound: from a probe, over a parameter offset δ either way, no
    hull vertex of any link moves more than lin·|δ| + quad·δ²/2; and it is tighter than the
    configuration-independent lever bound it refines."""
    checker = armopt.CollisionChecker(panda, armopt.Scene())
    tighter = []
    for _ in range(20):
        q0 = rng.uniform(panda.lower, panda.upper)
        dq = np.clip(q0 + rng.normal(scale=0.8, size=panda.n), panda.lower, panda.upper) - q0
        qp = q0 + rng.uniform() * dq
        _, _, _, lin, quad = (x[0] for x in _probe(checker, qp[None], np.abs(dq)[None]))  # what the check uses
        offsets = np.linspace(-1.0, 1.0, 401)
        poses = checker.link_poses(qp + offsets[:, None] * dq)
        for l, V in enumerate(checker.model.vertices):
            world = poses[:, l, None, :3, :3] @ V[..., None]
            world = world[..., 0] + poses[:, l, None, :3, 3]
            moved = np.linalg.norm(world - world[200], axis=-1).max(axis=1)
            bound = lin[l] * np.abs(offsets) + quad[l] * offsets**2 / 2
            assert np.all(moved <= bound + 1e-12), checker.link_names[l]
        lever = np.abs(dq) @ checker.model.motion_lever.T
        moving = lever > 0
        tighter.append(np.median(lin[moving] / lever[moving]))
    assert np.median(tighter) < 0.9


@pytest.mark.parametrize("look_ahead", [0.6, 1.9])
def test_continuous_check_reports_the_first_contact_with_any_look_ahead(dev_problem_files, rng, monkeypatch, look_ahead):
    """Far look-ahead probes land past contacts; the check must still report the first contact on
    the segment (no later than the first dense sample in collision), never one beyond it."""
    import armopt.collision.path_check as path_check

    monkeypatch.setattr(path_check, "LOOK_AHEAD", look_ahead)
    problem = armopt.load_problem(next(f for f in dev_problem_files if "cage/0003" in str(f)))
    robot, checker = problem.robot, armopt.CollisionChecker(problem.robot, problem.scene)
    found = 0
    for _ in range(12):
        q0 = problem.start
        q1 = np.clip(q0 + rng.normal(scale=0.6, size=robot.n), robot.lower, robot.upper)
        u = np.linspace(0, 1, 401)
        hits = [k for k, v in enumerate(u) if checker.in_collision(q0 + v * (q1 - q0))]
        exact = checker.check_path(np.vstack([q0, q1]))
        if hits:
            found += 1
            assert not exact.collision_free and exact.fraction <= u[hits[0]] + 1e-9
        elif exact.collision_free:
            assert exact.min_distance > 1e-4
    assert found >= 3


def test_check_path_reports_the_first_collision(panda):
    scene = armopt.Scene()
    scene.add_box("slab", (2.0, 2.0, 0.05), position=(0.0, 0.0, 0.9))
    checker = armopt.CollisionChecker(panda, scene)
    extended = panda.named_states["extended"]  # arm straight up, through the slab
    ready = panda.named_states["ready"]
    check = checker.check_path(np.vstack([ready, ready, extended]))
    assert not check.collision_free and check.segment == 1 and check.bodies[1] == "slab"
    assert checker.in_collision(extended) and not checker.in_collision(ready)
    free = checker.check_path(np.vstack([ready, ready]))
    assert free.collision_free and free.min_distance > 0


# ----------------------------------------------------------------------------- batched and exact minima
def test_trajectory_distances_agree_with_single_queries(panda, dev_problem_files):
    problem = armopt.load_problem(dev_problem_files[30])
    checker = armopt.CollisionChecker(problem.robot, problem.scene)
    Q = np.linspace(problem.start, problem.goal_joints, 12)
    td = checker.trajectory_distances(Q)
    for t, q in enumerate(Q):
        single = checker.distances(q)
        mine = td.discrete.waypoint == t
        np.testing.assert_allclose(np.sort(td.discrete.distance[mine]), np.sort(single.distance), atol=1e-9)
        if len(single):
            assert td.min_waypoint[t] == pytest.approx(min(single.distance.min(), np.inf))
            assert checker.min_distance(q) == pytest.approx(single.distance.min(), abs=1e-9)
        else:
            assert np.isinf(td.min_waypoint[t]) and checker.min_distance(q) > checker.max_distance


def test_min_distance_branch_and_bound_equals_brute_force(panda, dev_problem_files, rng):
    problem = armopt.load_problem(dev_problem_files[5])
    checker = armopt.CollisionChecker(problem.robot, problem.scene)
    for q in panda.random_configurations(10, rng):
        brute = checker.distances(q, max_distance=1e3)
        assert checker.min_distance(q) == pytest.approx(brute.distance.min(), abs=1e-9)


def test_self_collision_uses_srdf_and_skips_adjacent_links(panda):
    checker = armopt.CollisionChecker(panda, armopt.Scene())
    pairs = set(checker.self_pairs)
    assert ("panda_link0", "panda_link1") not in pairs  # adjacent (and in the SRDF)
    for a, b in pairs:
        assert tuple(sorted((a, b))) not in panda.disabled_collision_pairs
    # Hand folded back into the base.
    q = np.array([0.81, -0.84, -2.72, -3.09, 1.86, 3.48, 0.63])
    contacts = checker.distances(q, 0.0)
    assert checker.in_collision(q) and contacts.other_is_link.any()


def test_checkers_share_the_robot_data_until_what_it_depends_on_changes(iiwa, rng):
    """The robot-only data is computed once per robot; a change to the disabled pairs or the limits
    (prismatic levers depend on them) is picked up by the next checker."""
    first, second = armopt.CollisionChecker(iiwa, armopt.Scene()), armopt.CollisionChecker(iiwa, armopt.Scene())
    assert second.model is first.model
    Q = rng.uniform(iiwa.lower, iiwa.upper, (20, iiwa.n))
    assert [first.min_distance(q) for q in Q] == [second.min_distance(q) for q in Q]
    pair = first.self_pairs[0]
    try:
        iiwa.disabled_collision_pairs.add(tuple(sorted(pair)))
        third = armopt.CollisionChecker(iiwa, armopt.Scene())
        assert pair not in third.self_pairs and len(third.self_pairs) == len(first.self_pairs) - 1
    finally:
        iiwa.disabled_collision_pairs.discard(tuple(sorted(pair)))
    assert armopt.CollisionChecker(iiwa, armopt.Scene()).self_pairs == first.self_pairs
    robot = slider()
    before = armopt.CollisionChecker(robot, armopt.Scene()).model
    assert armopt.CollisionChecker(robot, armopt.Scene()).model is before
    robot.upper = robot.upper * 2.0
    after = armopt.CollisionChecker(robot, armopt.Scene()).model
    assert after is not before  # recomputed for the new limits
    prismatic = ~robot.chain.kernel_arrays.revolute
    assert np.all(after.motion_lever[:, prismatic] == before.motion_lever[:, prismatic])  # a slide's lever is 1 m/m
    revolute_after = after.motion_lever[:, ~prismatic]
    assert revolute_after.size == 0 or np.all(revolute_after >= before.motion_lever[:, ~prismatic])


def test_scene_changes_are_picked_up():
    robot = slider()
    scene = armopt.Scene()
    checker = armopt.CollisionChecker(robot, scene)
    assert checker.min_distance([0.0]) == np.inf
    scene.add_sphere("ball", 0.05, position=(0.5, 0, 0))
    assert checker.min_distance([0.0]) == pytest.approx(0.35, abs=1e-6)
    scene.remove("ball")
    assert checker.obstacle_names == []


def test_bad_queries_raise(panda):
    checker = armopt.CollisionChecker(panda, armopt.Scene())
    with pytest.raises(armopt.InvalidInputError, match="7 joint values"):
        checker.min_distance(np.zeros(3))
    with pytest.raises(armopt.InvalidInputError, match=r"\(T, 7\)"):
        checker.trajectory_distances(np.zeros(7))
    with pytest.raises(armopt.InvalidInputError, match="NaN"):
        checker.in_collision([np.nan] * 7)
    with pytest.raises(armopt.InvalidInputError, match="max_distance"):
        checker.distances(np.zeros(7), max_distance=-1)
    with pytest.raises(armopt.InvalidInputError, match="armopt.Robot"):
        armopt.CollisionChecker("panda", armopt.Scene())


# ----------------------------------------------------------------------------- the benchmark problems
def test_all_dev_problems_load_with_collision_free_starts_and_goals(dev_problem_files):
    for f in dev_problem_files:
        problem = armopt.load_problem(f)
        raw = json.loads(f.read_text())
        assert problem.id == raw["id"] and len(problem.scene) == len(raw["obstacles"])
        checker = armopt.CollisionChecker(problem.robot, problem.scene)
        for q in (problem.start, problem.goal_joints):
            assert problem.robot.within_limits(q)
            assert not checker.in_collision(q), f"{problem.id}: start/goal in collision"
            assert checker.min_distance(q) > 0


def _probe(checker, Q, speed, cutoff=np.inf):
    """The continuous check's compiled per-probe pass at configurations Q with joint speeds."""
    from armopt.kernels.collision import ProbeOutput, probe_bounds

    A, L = len(Q), checker.model.n_bodies
    out = ProbeOutput(
        np.empty((A, L, 4, 4)),
        np.empty((A, L, len(checker.obstacles))),
        np.empty((A, len(checker.model.self_pairs))),
        np.empty((A, L)),
        np.empty((A, L)),
    )
    probe_bounds(
        np.ascontiguousarray(Q),
        np.ascontiguousarray(speed),
        checker.model.links,
        checker.model.tree,
        checker.obstacles.arrays,
        checker.model.motion,
        cutoff,
        out,
    )
    return out


def _numpy_point_distances(obstacles, P):
    """numpy reference of the closed-form point–obstacle signed distances (N, 3) -> (N, O)."""
    arr = obstacles.arrays
    local = np.einsum("oji,noj->noi", arr.R, P[:, None, :] - arr.t[None])  # (N, O, 3) = Rᵀ (p − t)
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    prm = arr.params[None]
    out = np.empty(x.shape)
    box, sph, cyl, cap, mesh = (arr.code == c for c in range(5))
    q = np.abs(local) - prm[..., :3]
    out[:, box] = (np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0))[:, box]
    out[:, sph] = (np.linalg.norm(local, axis=-1) - prm[..., 0])[:, sph]
    dr, dz = np.hypot(x, y) - prm[..., 0], np.abs(z) - prm[..., 1]
    out[:, cyl] = (np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)) + np.minimum(np.maximum(dr, dz), 0))[:, cyl]
    zz = z - np.clip(z, -prm[..., 1], prm[..., 1])
    out[:, cap] = (np.sqrt(x * x + y * y + zz * zz) - prm[..., 0])[:, cap]
    out[:, mesh] = (np.linalg.norm(local - prm[..., :3], axis=-1) - prm[..., 3])[:, mesh]
    return out


def _numpy_bounds(checker, T, extra=0.0):
    """numpy reference of the sphere bounds at body poses T (K, L, 4, 4): (K, L, O) and (K, P)."""
    model = checker.model
    C = np.matmul(T[..., None, :3, :3], model.sphere_centers[..., None])[..., 0] + T[..., None, :3, 3]  # (K, L, S, 3)
    sd = _numpy_point_distances(checker.obstacles, C.reshape(-1, 3)).reshape(*C.shape[:-1], -1)
    d_obs = (sd - (model.sphere_radii + extra)[..., None]).min(axis=2)
    a, b = model.self_pairs[:, 0], model.self_pairs[:, 1]
    gap = np.linalg.norm(C[:, a, :, None] - C[:, b, None, :], axis=-1)
    gap -= model.sphere_radii[a][:, :, None] + model.sphere_radii[b][:, None, :]
    return d_obs, gap.min(axis=(-1, -2)), C


def _mixed_scene():
    import trimesh

    scene = armopt.Scene()
    scene.add_box("box", (0.3, 0.2, 0.4), (0.5, 0.1, 0.3), (0.9, 0.1, 0.3, 0.3))
    scene.add_sphere("sphere", 0.1, (0.2, -0.5, 0.6))
    scene.add_cylinder("cylinder", 0.05, 0.5, (-0.4, 0.2, 0.4), (0.8, 0.6, 0.0, 0.0))
    scene.add_capsule("capsule", 0.07, 0.3, (0.1, 0.5, 0.9), (0.6, 0.0, 0.8, 0.0))
    scene.add_mesh("mesh", trimesh.creation.icosphere(radius=0.15), (0.4, 0.4, 0.2))
    return scene


def test_compiled_broad_phase_equals_the_numpy_reference(panda, rng):
    """The compiled sphere bounds (waypoints and swept segments) equal a numpy evaluation of the
    same closed forms, and are lower bounds on the convex pieces' coal distances."""
    from armopt.collision.broad_phase import sphere_bounds, swept_bounds

    checker = armopt.CollisionChecker(panda, _mixed_scene(), max_distance=10.0)
    Q = panda.random_configurations(8, rng)
    T = checker.link_poses(Q)
    d_obs, d_self = sphere_bounds(checker.model, checker.obstacles, T)
    ref_obs, ref_self, C = _numpy_bounds(checker, T)
    np.testing.assert_allclose(d_obs, ref_obs, atol=1e-12)
    np.testing.assert_allclose(d_self, ref_self, atol=1e-12)
    P = C.reshape(-1, 3)
    np.testing.assert_allclose(point_distances(checker.obstacles, P), _numpy_point_distances(checker.obstacles, P), atol=1e-12)
    half = np.linalg.norm(C[1:] - C[:-1], axis=-1) / 2.0  # each sphere's two centres: the midpoint sphere grown by half
    sw = swept_bounds(checker.model, checker.obstacles, T)
    Cm = (C[:-1] + C[1:]) / 2.0
    sd = _numpy_point_distances(checker.obstacles, Cm.reshape(-1, 3)).reshape(*Cm.shape[:-1], -1)
    np.testing.assert_allclose(sw, (sd - (checker.model.sphere_radii + half)[..., None]).min(axis=2), atol=1e-12)
    td = checker.trajectory_distances(Q[:1], max_distance=10.0, swept=False)
    c = td.discrete
    assert c.other_is_link.any() and not c.other_is_link.all()
    bound = np.empty(len(c))
    for k in range(len(c)):
        if c.other_is_link[k]:
            p = checker.self_pairs.index((checker.link_names[c.link[k]], checker.link_names[c.other[k]]))
            bound[k] = d_self[0, p]
        else:
            bound[k] = d_obs[0, c.link[k], c.other[k]]
    assert np.all(bound <= c.distance + 1e-9)


@pytest.mark.parametrize("cutoff", [0.0, 0.05, 0.15])
def test_coarse_spheres_beyond_the_cutoff_are_lower_bounds_and_exact_below_it(cutoff, rng):
    """Beyond the cutoff a pair may be bounded by its bodies' or links' enclosing spheres: never
    above the exact sphere bound, never at or below the cutoff; at or below it, the exact one. On
    Baxter, whose 150 bodies (CoACD pieces) make 3437 self pairs, with obstacles around."""
    from armopt.collision.broad_phase import sphere_bounds, swept_bounds

    need_bench()
    problem = armopt.load_problem(next((BENCH / "mbm" / "baxter_dev").glob("*/0001.json")))
    checker = armopt.CollisionChecker(problem.robot, problem.scene)
    Q = np.vstack([problem.start, problem.robot.random_configurations(7, rng)])
    T = checker.link_poses(Q)
    (ex_obs, ex_self), (d_obs, d_self) = (
        sphere_bounds(checker.model, checker.obstacles, T),
        sphere_bounds(checker.model, checker.obstacles, T, cutoff),
    )
    ex_sw, d_sw = swept_bounds(checker.model, checker.obstacles, T), swept_bounds(checker.model, checker.obstacles, T, cutoff)
    probe_ex, probe = _probe(checker, Q, np.ones_like(Q)), _probe(checker, Q, np.ones_like(Q), cutoff)
    for exact, coarse in ((ex_obs, d_obs), (ex_self, d_self), (probe_ex.d_obs, probe.d_obs), (probe_ex.d_self, probe.d_self)):
        assert np.all(coarse <= exact)
        np.testing.assert_array_equal(coarse[exact <= cutoff], exact[exact <= cutoff])
        assert np.all(coarse[coarse != exact] > cutoff)
    # Swept: the enclosing sphere's sweep contains the whole swept hull (the per-sphere midpoint
    # spheres do not, quite): where it is used it is above the cutoff, elsewhere the bound is unchanged.
    np.testing.assert_array_equal(d_sw[d_sw <= cutoff], ex_sw[d_sw <= cutoff])
    assert np.all(d_sw[d_sw != ex_sw] > cutoff)
    assert np.mean(d_self != ex_self) > 0.5  # most pairs were bounded coarsely
    np.testing.assert_array_equal(probe.T, probe_ex.T)
    np.testing.assert_array_equal(probe.lin, probe_ex.lin)


def test_compiled_probe_geometry_equals_the_numpy_reference(panda, rng):
    """The continuous check's compiled per-probe pass (link poses, sphere bounds to every obstacle
    shape and between self pairs, motion coefficients) equals a numpy reference."""
    checker = armopt.CollisionChecker(panda, _mixed_scene())
    chain = panda.chain
    Q = panda.random_configurations(6, rng)
    speed = np.abs(rng.normal(size=Q.shape))
    T, d_obs, d_self, lin, quad = _probe(checker, Q, speed)
    Tj = chain.joint_poses(Q)
    T_ref = checker.link_poses(Q)
    ref_obs, ref_self, C = _numpy_bounds(checker, T_ref)
    np.testing.assert_allclose(T, T_ref, atol=1e-12)
    np.testing.assert_allclose(d_obs, ref_obs, atol=1e-12)
    np.testing.assert_allclose(d_self, ref_self, atol=1e-12)
    lin_ref, quad_ref = _motion_coefficients(checker, speed, Tj, C)
    np.testing.assert_allclose(lin, lin_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(quad, quad_ref, rtol=1e-12, atol=1e-12)


def _motion_coefficients(checker, joint_speed, Tj, C):
    """numpy reference of the compiled motion coefficients (lin, quad), each (A, L): lin = Σⱼ sⱼ Rⱼ,
    Rⱼ bounding the distance of link l from joint j's axis at the probe (1 for a prismatic joint,
    0 where j does not move l); quad = Σⱼ sⱼ Σᵢ₍after j₎ sᵢ leverₗᵢ bounds how fast Rⱼ can grow."""
    chain, model = checker.robot.chain.kernel_arrays, checker.model
    axes = np.einsum("anij,nj->ani", Tj[:, :, :3, :3], chain.axis)  # (A, n, 3) world axes
    rel = C[:, :, :, None, :] - Tj[:, None, None, :, :3, 3]  # (A, L, S, n, 3)
    along = np.einsum("alsni,ani->alsn", rel, axes)
    dist = np.sqrt(np.maximum(np.einsum("alsni,alsni->alsn", rel, rel) - along * along, 0.0))
    R = (dist + model.sphere_radii[None, :, :, None]).max(axis=2)  # (A, L, n)
    R[:, :, ~chain.revolute] = 1.0
    R *= model.motion.link_ancestors
    lin = np.einsum("aj,alj->al", joint_speed, R)
    after = np.einsum("ai,li,ij->alj", joint_speed, model.motion_lever, model.motion.strict_ancestors)
    quad = np.einsum("aj,alj->al", joint_speed * chain.revolute, after)
    return lin, quad


def _body_radius(clear, speed, A1, B2):
    """numpy reference of kernels.collision.body_step: the larger of d / speed and the root of
    A1 δ + B2 δ² / 2 = d (elementwise; inf with nothing to hit)."""
    dl = np.maximum(clear, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_lever = np.where(speed > 0, dl / speed, np.inf)
        disc = np.sqrt(A1 * A1 + 2.0 * B2 * dl)
        r_local = np.where((A1 + disc > 0) & np.isfinite(dl), 2.0 * dl / (A1 + disc), np.inf)
    return np.maximum(r_lever, r_local)


def _pair_radius(clear, speed):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(speed > 0, np.maximum(clear, 0.0) / speed, np.inf)


def test_refining_only_the_bounds_that_widen_the_step_gives_the_step_of_refining_all(rng):
    """The continuous check's selective refinement (UR5 pieces: many near bounds per step) gives
    every probe the step it would get with every near bound replaced by the pieces' distance, and
    leaves only values that are still lower bounds (never above the pieces' distance)."""
    from armopt.collision import path_check as pc
    from armopt.collision.narrow_phase import NarrowPhase

    need_bench()
    problem = armopt.load_problem(sorted((BENCH / "mbm" / "ur5_dev").glob("*/*.json"))[9])
    checker = armopt.CollisionChecker(problem.robot, problem.scene)
    m, tol, skipped = checker.model, 1e-4, 0
    for _ in range(60):
        Q = np.clip(problem.start + rng.normal(scale=0.6, size=(3, problem.robot.n)), problem.robot.lower, problem.robot.upper)
        speed = np.abs(rng.normal(size=Q.shape))
        sp_obs, sp_self = speed @ m.motion_lever.T, speed @ m.self_lever.T
        raw = _probe(checker, Q, speed, pc.PROBE_CUTOFF)
        steps, values = [], []
        for selective in (False, True):
            narrow = NarrowPhase(m, checker.obstacles)  # fresh coal functors for each way
            validator = pc.PathValidator(m, narrow)
            T, A1, B2 = raw.T, raw.lin, raw.quad
            d_obs, d_self = raw.d_obs.copy(), raw.d_self.copy()
            limit = tol if selective else pc.NARROW_DISTANCE
            for a, l, o in zip(*np.nonzero(d_obs <= limit)):
                d_obs[a, l, o] = narrow.body_obstacle(T[a, l], l, o)
            for a, p in zip(*np.nonzero(d_self <= limit)):
                d_self[a, p] = narrow.body_body(T[a], *m.pair_list[p], p)
            validator.confirm(T, d_obs, d_self, tol, list(zip(*np.nonzero(d_obs <= tol))), list(zip(*np.nonzero(d_self <= tol))))
            if selective:
                validator.refine(T, d_obs, d_self, sp_obs, sp_self, A1, B2, tol)
                near = (raw.d_obs > tol) & (raw.d_obs <= pc.NARROW_DISTANCE)
                skipped += np.count_nonzero(near & (d_obs == raw.d_obs))
            clear = d_obs.min(axis=2)
            steps.append(np.minimum(_body_radius(clear, sp_obs, A1, B2).min(axis=1), _pair_radius(d_self, sp_self).min(axis=1)))
            values.append((d_obs, d_self))
        np.testing.assert_allclose(steps[1], steps[0], rtol=1e-9, atol=0)
        assert np.all(values[1][0] <= values[0][0] + 1e-9) and np.all(values[1][1] <= values[0][1] + 1e-9)
    assert skipped > 20  # the selection left near bounds unrefined (79 here)


def test_the_compiled_triage_and_refine_selection_equal_their_numpy_reference(rng):
    """near_entries and refine_candidates (the continuous check's per-probe passes over every
    bound) pick the entries the numpy formulation picks, in its order, with its steps."""
    from armopt.kernels import collision as ck

    tol, narrow = 1e-4, 0.05
    for A, L, O, P in [(3, 4, 2, 5), (1, 1, 0, 0), (5, 6, 3, 0), (2, 3, 0, 7)]:
        for _ in range(20):
            d_obs = rng.uniform(-0.01, 0.12, (A, L, O))
            d_obs[rng.random(d_obs.shape) < 0.2] = np.inf
            d_self = rng.uniform(-0.01, 0.12, (A, P))
            sp_obs, sp_self = rng.uniform(0, 2, (A, L)), rng.uniform(0, 2, (A, P))
            sp_obs[rng.random(sp_obs.shape) < 0.2] = 0.0
            sp_self[rng.random(sp_self.shape) < 0.2] = 0.0
            A1, B2 = rng.uniform(0, 1, (A, L)), rng.uniform(0, 1, (A, L))
            for refine_all, t in [(0, tol), (10**6, tol), (0, 0.08), (10**6, 0.08)]:  # 0.08: a tolerance above narrow
                many, obs, pairs = ck.near_entries(d_obs, d_self, narrow, t, refine_all)
                assert many == (np.count_nonzero(d_obs <= narrow) + np.count_nonzero(d_self <= narrow) > refine_all)
                bound = t if many else max(narrow, t)
                np.testing.assert_array_equal(obs, np.argwhere(d_obs <= bound).reshape(-1, 3))
                np.testing.assert_array_equal(pairs, np.argwhere(d_self <= bound).reshape(-1, 2))
            offsets, keys, steps, fixed = ck.refine_candidates(d_obs, d_self, sp_obs, sp_self, A1, B2, tol, narrow)
            r_obs = _body_radius(d_obs, sp_obs[:, :, None], A1[:, :, None], B2[:, :, None])
            r_self = _pair_radius(d_self, sp_self)
            cand_obs, cand_self = (d_obs > tol) & (d_obs <= narrow), (d_self > tol) & (d_self <= narrow)
            ref_fixed = np.minimum(
                np.where(cand_obs, np.inf, r_obs).reshape(A, -1).min(axis=1, initial=np.inf),
                np.where(cand_self, np.inf, r_self).min(axis=1, initial=np.inf),
            )
            np.testing.assert_array_equal(fixed, ref_fixed)
            for a in range(A):
                ko = np.flatnonzero((cand_obs[a] & (r_obs[a] < ref_fixed[a])).ravel())
                ks = np.flatnonzero(cand_self[a] & (r_self[a] < ref_fixed[a]))
                ref_steps = np.concatenate([r_obs[a].ravel()[ko], r_self[a, ks]])
                order = np.argsort(ref_steps, kind="stable")
                np.testing.assert_array_equal(keys[offsets[a] : offsets[a + 1]], np.concatenate([ko, L * O + ks])[order])
                np.testing.assert_array_equal(steps[offsets[a] : offsets[a + 1]], ref_steps[order])


def test_a_tolerance_above_the_narrow_distance_asks_the_exact_geometry():
    """With a tolerance above NARROW_DISTANCE, a sphere bound within it but beyond the narrow
    distance is confirmed on the exact geometry like any other (0.11 m apart, tolerance 0.1 m: free;
    the listed entries alone took its 65 mm sphere bound for a contact)."""
    from armopt.collision.path_check import NARROW_DISTANCE

    robot = slider((0.2, 0.2, 0.2))
    scene = armopt.Scene()
    scene.add_sphere("ball", 0.05, (0.0, 0.26, 0.0))  # 0.11 m from the box
    checker = armopt.CollisionChecker(robot, scene)
    assert NARROW_DISTANCE < 0.1
    result = checker.check_path(np.array([[0.0], [0.01]]), tolerance=0.1)
    assert result.collision_free and result.min_distance == pytest.approx(0.11, abs=1e-6)
    assert not checker.check_path(np.array([[0.0], [0.01]]), tolerance=0.12).collision_free


def test_a_probe_clears_only_what_keeps_the_margin():
    """step_radii: a body at clearance d whose points move at most s per unit of the path parameter
    clears the radius r with d − s·r = margin (the lever bound; the local bound can only add to it),
    so every point of the cleared interval keeps the margin; a self pair likewise."""
    from armopt.kernels import collision as ck

    d_obs, d_self = np.array([[[0.30]]]), np.array([[0.50]])
    speed_obs, speed_self = np.array([[2.0]]), np.array([[4.0]])
    A1, B2 = np.array([[1e9]]), np.array([[0.0]])  # a local bound that clears nothing: the lever decides
    for margin in (0.0, 0.05, 0.1):
        radius, row_min = np.empty(1), np.empty(1)
        ck.step_radii(d_obs, d_self, np.zeros(1, dtype=np.int64), speed_obs, speed_self, A1, B2, margin, radius, row_min)
        assert radius[0] == pytest.approx(min((0.30 - margin) / 2.0, (0.50 - margin) / 4.0))
        assert row_min[0] == pytest.approx(0.30)


def test_a_path_called_free_keeps_its_clearance_between_probes():
    """check_path: dense samples of random segments called free stay at least KEEP × tolerance
    from a collision (the steps used to be sized by the full clearance: at tolerance 0.1 m one
    segment called free came 87 mm from the ball)."""
    from armopt.collision.path_check import KEEP
    from tests.test_any_arm import _two_arms

    robot = armopt.Robot.from_urdf_string(_two_arms(), joints=["left_shoulder", "left_elbow", "right_shoulder", "right_elbow"])
    scene = armopt.Scene()
    scene.add_sphere("ball", 0.08, position=(0.5, 0.0, 0.0))
    scene.add_box("wall", (0.05, 2.0, 0.5), position=(0.9, 0.0, 0.0))
    checker = armopt.CollisionChecker(robot, scene)
    rng, tol, free = np.random.default_rng(1), 0.1, 0
    for _ in range(60):
        a = rng.uniform(robot.lower, robot.upper)
        b = np.clip(a + rng.normal(0, 0.6, robot.n), robot.lower, robot.upper)
        if (
            min(checker.min_distance(a), checker.min_distance(b)) <= tol
            or not checker.check_path(np.vstack([a, b]), tolerance=tol).collision_free
        ):
            continue
        free += 1
        closest = min(checker.min_distance(a + t * (b - a)) for t in np.linspace(0, 1, 101))
        assert closest >= KEEP * tol - 1e-9, f"segment {a} -> {b} called free comes {closest:.4f} m from a collision"
    assert free > 10  # the property was exercised


def test_a_contact_the_continuous_check_reports_is_one_on_the_exact_geometry():
    """Where the selective refinement computes a piece distance within the tolerance, the exact
    geometry decides, as for the bounds confirmed before it: UR5 table_under_pick/0001's start has
    its forearm and wrist pieces overlapping by 0.05 mm while their meshes are 6.7 mm apart, and
    the straight line from it was reported in contact at the start (fraction 0 of segment 0)."""
    need_bench()
    problem = armopt.load_problem(BENCH / "mbm" / "ur5_dev" / "table_under_pick" / "0001.json")
    checker = armopt.CollisionChecker(problem.robot, problem.scene)
    assert not checker.in_collision(problem.start)
    Q = np.linspace(problem.start, problem.goal_joints, 8)
    check = checker.check_path(Q)
    assert not check.collision_free  # the straight line does pass through the robot itself
    assert (check.segment, check.fraction) != (0, 0.0)
    q = Q[check.segment] + check.fraction * (Q[check.segment + 1] - Q[check.segment])
    assert checker.exact_clearance(q, *check.bodies, armopt.collision.CONTACT_TOLERANCE) == 0.0
    assert check.distance <= 0.0

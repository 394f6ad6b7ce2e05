"""Robots and scenes as users bring them: empty scenes, groups, URDFs as tools write them."""

import numpy as np
import pytest

import armopt


@pytest.mark.parametrize("self_collision", [True, False])
def test_empty_scene_path_check_finishes(iiwa, self_collision):
    checker = armopt.CollisionChecker(iiwa, armopt.Scene(), self_collision=self_collision)
    res = checker.check_path([np.zeros(7), np.full(7, 0.3)])
    assert res.collision_free and res.iterations < 50


def test_empty_scene_plans(iiwa):
    q0 = iiwa.clip(np.zeros(7))
    goal = iiwa.clip(q0 + 0.3)
    res = armopt.plan(iiwa, armopt.Scene(), q0, armopt.JointGoal(goal))
    assert res.success, res.message
    np.testing.assert_allclose(res.waypoints[-1], goal, atol=1e-3)
    checker = armopt.CollisionChecker(iiwa, armopt.Scene())
    assert checker.check_trajectory(res.trajectory).collision_free


TWO_ARMS = """<?xml version="1.0" encoding="utf-8"?>
<robot name="two_arms">
  <link name="base"><collision><origin xyz="-0.3 0 0"/><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
{arms}
</robot>
"""
ARM = """
  <link name="{s}_upper"><collision><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.06 0.06"/></geometry></collision></link>
  <link name="{s}_fore"><collision><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.06 0.06"/></geometry></collision></link>
  <link name="{s}_tool"/>
  <joint name="{s}_shoulder" type="revolute"><parent link="base"/><child link="{s}_upper"/><origin xyz="0 {y} 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="{s}_elbow" type="revolute"><parent link="{s}_upper"/><child link="{s}_fore"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="{s}_flange" type="fixed"><parent link="{s}_fore"/><child link="{s}_tool"/><origin xyz="0.3 0 0"/></joint>
"""


def _two_arms() -> str:
    return TWO_ARMS.format(arms=ARM.format(s="left", y=0.35) + ARM.format(s="right", y=-0.35))


def test_urdf_with_encoding_declaration_loads_and_defaults_ask_for_a_group():
    # Two arms from one base: no default chain; the error says how to choose.
    with pytest.raises(armopt.RobotModelError, match="branches at 'base' into 2 arms"):
        armopt.Robot.from_urdf_string(_two_arms())
    robot = armopt.Robot.from_urdf_string(_two_arms(), joints=["left_shoulder", "left_elbow"])
    assert robot.joint_names == ["left_shoulder", "left_elbow"] and robot.tip_link == "left_tool"


def test_group_by_joint_list_holds_the_other_joints():
    held = armopt.Robot.from_urdf_string(_two_arms(), joints=["right_shoulder", "left_shoulder"], fixed_joints={"left_elbow": 0.5})
    assert held.joint_names == ["right_shoulder", "left_shoulder"]  # the order given
    assert held.fixed_joints == {"left_elbow": 0.5, "right_elbow": 0.0}
    T = held.fk(np.array([0.0, 0.0]), "left_tool")
    np.testing.assert_allclose(T[:3, 3], [0.3 + 0.3 * np.cos(0.5), 0.35 + 0.3 * np.sin(0.5), 0.0], atol=1e-12)
    # Each joint column moves only its own arm.
    J = held.jacobian(np.array([0.2, -0.1]), "left_tool")
    assert np.allclose(J[:, 0], 0.0) and not np.allclose(J[:, 1], 0.0)
    with pytest.raises(armopt.InvalidInputError, match="in the planning group"):
        armopt.Robot.from_urdf_string(_two_arms(), joints=["left_shoulder"], fixed_joints={"left_shoulder": 0.1})
    with pytest.raises(armopt.InvalidInputError, match="outside its limits"):
        armopt.Robot.from_urdf_string(_two_arms(), joints=["left_shoulder"], fixed_joints={"left_elbow": 2.5})
    with pytest.raises(armopt.InvalidInputError, match="listed before"):
        armopt.Robot.from_urdf_string(_two_arms(), joints=["left_elbow", "left_shoulder"])
    with pytest.raises(armopt.UnknownNameError, match="known joints"):
        armopt.Robot.from_urdf_string(_two_arms(), joints=["left_wrist"])


def test_two_arms_that_would_hit_each_other_are_kept_apart():
    robot = armopt.Robot.from_urdf_string(_two_arms(), joints=["left_shoulder", "right_shoulder"])
    checker = armopt.CollisionChecker(robot, armopt.Scene())
    assert ("left_upper", "right_upper") in checker.self_pairs
    start, goal = np.array([-np.pi / 2, 0.0]), np.array([0.0, np.pi / 2])
    assert not checker.in_collision(start) and not checker.in_collision(goal)
    assert not checker.check_path(np.vstack([start, goal])).collision_free  # the straight line crosses the arms
    res = armopt.plan(robot, armopt.Scene(), start, armopt.JointGoal(goal))
    assert res.success, res.message
    assert checker.check_path(res.waypoints).collision_free
    assert checker.check_trajectory(res.trajectory).collision_free


def test_both_grippers_of_a_two_armed_group_reach_their_own_poses():
    robot = armopt.Robot.from_urdf_string(_two_arms(), joints=["left_shoulder", "left_elbow", "right_shoulder", "right_elbow"])
    assert robot.tip_links == ["left_tool", "right_tool"]
    q_goal = np.array([0.4, 0.6, -0.5, -0.4])
    goals = [armopt.PoseGoal(f, *armopt.matrix_to_pose(robot.fk(q_goal, f))) for f in ("left_tool", "right_tool")]
    res = armopt.plan(robot, armopt.Scene(), np.zeros(4), goals)
    assert res.success, res.message
    for g in goals:
        np.testing.assert_allclose(robot.fk(res.waypoints[-1], g.frame)[:3, 3], g.position, atol=5e-3)
    ik = armopt.solve_ik(robot, [robot.fk(q_goal, f) for f in ("left_tool", "right_tool")], ["left_tool", "right_tool"])
    assert ik.success and ik.position_error <= 1e-4
    for f in ("left_tool", "right_tool"):
        np.testing.assert_allclose(robot.fk(ik.q, f)[:3, 3], robot.fk(q_goal, f)[:3, 3], atol=1e-4)


def test_loading_as_users_ship_robots(tmp_path):
    path = tmp_path / "arms.urdf"
    path.write_bytes(_two_arms().encode("utf-8"))
    srdf = '<robot name="two_arms"><group name="left"><joint name="left_shoulder"/><joint name="left_elbow"/></group></robot>'
    robot = armopt.Robot.from_urdf(path, srdf)  # SRDF as text
    assert robot.group_name == "left" and robot.joint_names == ["left_shoulder", "left_elbow"]
    (tmp_path / "arms.srdf").write_text(srdf)
    assert armopt.Robot.from_urdf(path, str(tmp_path / "arms.srdf"), str(tmp_path)).package_dirs == (tmp_path,)
    with pytest.raises(armopt.UnknownNameError, match="known SRDF groups: 'left'"):
        armopt.Robot.from_urdf(path, srdf, group="right")
    xacro = tmp_path / "arms.urdf.xacro"
    xacro.write_text(_two_arms())
    with pytest.raises(armopt.RobotModelError, match="expand it to a URDF first"):
        armopt.Robot.from_urdf(xacro)
    macro = (
        _two_arms()
        .replace("<robot name", '<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name')
        .replace("</robot>", '<xacro:include filename="more.xacro"/></robot>')
    )
    with pytest.raises(armopt.RobotModelError, match="xacro macros"):
        armopt.Robot.from_urdf_string(macro, joints=["left_shoulder"])
    with pytest.raises(armopt.RobotModelError, match="not well-formed"):
        armopt.Robot.from_urdf_string(_two_arms()[:-20])
    with pytest.raises(armopt.InvalidInputError, match="package_dirs must be a folder or a list"):
        armopt.Robot.from_urdf(path, package_dirs=3)
    with pytest.raises(armopt.InvalidInputError, match="srdf must be a path"):
        armopt.Robot.from_urdf(path, srdf=42)


def test_disabled_pairs_derived_without_an_srdf(tmp_path, panda):
    from armopt.srdf import derive_disabled_pairs, write_srdf

    bare = armopt.Robot.from_urdf(panda.source, package_dirs=panda.package_dirs)
    assert not bare.disabled_collision_pairs
    found = derive_disabled_pairs(bare, samples=300)
    # MoveIt's setup assistant, as shipped in the Panda's SRDF: nearly every pair it disabled is found.
    moveit = panda.disabled_collision_pairs
    assert len(moveit & set(found.pairs)) >= 0.9 * len(moveit)
    assert ("panda_link0", "panda_link1") in found.pairs and found.pairs[("panda_link0", "panda_link1")] == "adjacent"
    write_srdf(bare, found, tmp_path / "panda.srdf")
    reread = armopt.Robot.from_urdf(panda.source, tmp_path / "panda.srdf", panda.package_dirs)
    assert reread.disabled_collision_pairs == set(found.pairs)
    assert reread.joint_names == bare.joint_names
    # The pairs called "never" stay apart in configurations the sampling did not see (seeded).
    free = armopt.CollisionChecker(bare, armopt.Scene())
    names = free.link_names
    never = set(found.by_reason("never"))
    hits = 0
    for q in bare.random_configurations(200, np.random.default_rng(99)):
        c = free.distances(q, 0.0)
        hits += sum(tuple(sorted((names[i], names[j]))) in never for i, j, s in zip(c.link, c.other, c.other_is_link) if s)
    assert hits <= 1


def _erd_robots():
    try:
        import cmeel
    except ImportError:
        return None
    from pathlib import Path

    root = Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
    return root if root.is_dir() else None


ERD = {
    # UR5 as example-robot-data ships it: an encoding declaration, no SRDF (the default chain).
    "ur5": dict(urdf="ur_description/urdf/ur5_robot.urdf"),
    "kinova": dict(urdf="kinova_description/robots/kinova.urdf", srdf="kinova_description/srdf/kinova.srdf"),
    "so100": dict(urdf="so_arm_description/urdf/so100.urdf"),
    "tiago_arm": dict(urdf="tiago_description/robots/tiago.urdf", base_link="torso_lift_link", tip_link="arm_7_link"),
}


def _clutter(robot, rng) -> armopt.Scene:
    """Four boxes where the arm reaches, none on its base."""
    lo, hi = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    tips = robot.fk(rng.uniform(lo, hi, size=(100, robot.n)))[:, :3, 3]
    base = robot.fk(robot.clip(np.zeros(robot.n)), robot.base_link)[:3, 3]
    reach = float(np.percentile(np.linalg.norm(tips - base, axis=1), 90))
    scene = armopt.Scene()
    checker = armopt.CollisionChecker(robot, scene)
    rest = robot.clip(np.zeros(robot.n))
    for c in tips[np.linalg.norm(tips - base, axis=1) > 0.5 * reach]:
        scene.add_box(f"box{len(scene)}", size=[0.1 * reach] * 3, position=c)
        contacts = checker.distances(rest, 0.0)
        if np.any(~contacts.other_is_link):  # on the robot's body at rest (a mobile base, a torso): not clutter
            scene.remove(f"box{len(scene) - 1}")
        if len(scene) == 4:
            break
    return scene


@pytest.mark.parametrize("name", sorted(ERD))
def test_arms_as_example_robot_data_ships_them(name):
    root = _erd_robots()
    assert root is not None, "example-robot-data is in the test extra: pip install -e '.[test]'"
    spec = ERD[name]
    robot = armopt.Robot.from_urdf(
        root / spec["urdf"], root / spec["srdf"] if "srdf" in spec else None, root, spec.get("base_link"), spec.get("tip_link")
    )
    rng = np.random.default_rng(3)
    lo, hi = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    for scene in (armopt.Scene(), _clutter(robot, rng)):
        checker = armopt.CollisionChecker(robot, scene)
        pairs = []
        for _ in range(500):
            a, b = rng.uniform(lo, hi, size=(2, robot.n))
            if not checker.in_collision(a) and not checker.in_collision(b):
                pairs.append((a, b))
            if len(pairs) == 2:
                break
        assert len(pairs) == 2, f"{name}: no collision-free start and goal in 500 random tries"
        ok = 0
        for a, b in pairs:
            res = armopt.plan(robot, scene, a, armopt.JointGoal(b), checker=checker)
            if res.success:  # never a success that the exact check does not confirm
                assert checker.check_path(res.waypoints).collision_free
                assert checker.check_trajectory(res.trajectory).collision_free
                ok += 1
        assert ok >= 1, f"{name}: no random motion planned in a scene of {len(scene)} obstacles"


def test_upload_set_is_exactly_what_the_urdf_references(tmp_path):
    from armopt.robot_files import referenced_files

    pkg = tmp_path / "ws" / "my_arm"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "meshes" / "tex").mkdir(parents=True)
    box = "solid b\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid b\n"
    (pkg / "meshes" / "link.stl").write_text(box)
    (pkg / "meshes" / "link.obj").write_text("mtllib link.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (pkg / "meshes" / "link.mtl").write_text("newmtl m\nmap_Kd tex/skin.png\n")
    (pkg / "meshes" / "tex" / "skin.png").write_bytes(b"png")
    (pkg / "meshes" / "unused.stl").write_text(box)
    (pkg / "meshes" / "abs.stl").write_text(box)  # named by its absolute path below
    urdf = pkg / "urdf" / "arm.urdf"
    urdf.write_text(
        f"""<?xml version="1.0" encoding="utf-8"?>
<robot name="arm"><link name="a">
  <visual><geometry><mesh filename="package://my_arm/meshes/link.obj"/></geometry></visual>
  <collision><geometry><mesh filename="package://my_arm/meshes/link.stl"/></geometry></collision></link>
  <link name="b"><visual><geometry><mesh filename="{pkg / "meshes" / "abs.stl"}"/></geometry></visual></link>
  <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
</robot>"""
    )
    found = referenced_files(urdf)  # the URDF sits in its package: no package_dirs needed
    assert not found.missing
    keys = set(found.files)
    assert {"my_arm/meshes/link.obj", "my_arm/meshes/link.stl", "my_arm/meshes/link.mtl", "my_arm/meshes/tex/skin.png"} <= keys
    assert not any("unused" in k for k in keys)
    (absolute,) = [k for k in keys if k.startswith("_files/")]
    assert absolute.endswith("/abs.stl") and absolute in found.urdf and str(tmp_path) not in found.urdf
    missing = referenced_files(urdf, urdf_text=urdf.read_text().replace("link.stl", "gone.stl"))
    assert missing.missing == ["package://my_arm/meshes/gone.stl"]


VISUAL_ONLY = """<robot name="visual_only">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="camera"><visual><geometry><box size="0.02 0.02 0.02"/></geometry></visual></link>
  <link name="arm"><visual><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.05 0.05"/></geometry></visual>
    <collision><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.05 0.05"/></geometry></collision></link>
  <link name="jaw"><visual><origin xyz="0.05 0 0"/><geometry><box size="0.1 0.04 0.04"/></geometry></visual></link>
  <joint name="mount" type="fixed"><parent link="base"/><child link="camera"/><origin xyz="0 0 0.1"/></joint>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="wrist" type="fixed"><parent link="arm"/><child link="jaw"/><origin xyz="0.3 0 0"/></joint>
</robot>"""


def test_links_without_collision_geometry_are_named_once(caplog):
    # SO-100 as example-robot-data ships it: its gripper and jaw have meshes to show, none to collide.
    from armopt.collision.robot_geometry import visual_only_links

    with caplog.at_level("WARNING", logger="armopt"):
        robot = armopt.Robot.from_urdf_string(VISUAL_ONLY)
        checker = armopt.CollisionChecker(robot, armopt.Scene())
        armopt.CollisionChecker(robot, armopt.Scene())
        armopt.plan(robot, armopt.Scene(), [0.0], armopt.JointGoal([0.5]), armopt.PlanOptions(link_padding={"arm": 0.01}))  # a view
    said = [r.getMessage() for r in caplog.records if "no <collision> element" in r.getMessage()]
    assert len(said) == 1 and "links jaw have visual geometry" in said[0]  # the camera does not move: not named
    assert visual_only_links(robot) == ["camera", "jaw"] and visual_only_links(robot, moving=True) == ["jaw"]
    # What the warning is about: a box where the jaw is, and no contact.
    scene = armopt.Scene()
    scene.add_box("on_jaw", size=[0.05, 0.05, 0.05], position=robot.fk(np.zeros(1), "jaw")[:3, 3] + [0.05, 0, 0])
    assert not armopt.CollisionChecker(robot, scene).in_collision(np.zeros(1))
    assert "camera" not in checker.link_names and "arm" in checker.link_names

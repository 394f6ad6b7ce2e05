"""The default planning group on arms nobody here wrote, and SRDFs that do not fit their URDF."""

import logging
from pathlib import Path

import numpy as np
import pytest

import armopt
from armopt.groups import Srdf, Tree, resolve_group
from armopt.robot import _parse_urdf


def _erd() -> Path:
    import cmeel

    root = Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
    assert root.is_dir(), "example-robot-data is in the test extra: pip install -e '.[test]'"
    return root


def _tree(rel: str) -> Tree:
    return Tree.of(_parse_urdf((_erd() / rel).read_bytes().decode("utf-8")))


def test_z1_default_group_stops_at_the_gripper_stator():
    # z1: six arm joints, then a fixed gripper stator and one revolute jaw (no branch, no mimic).
    tree = _tree("z1_description/urdf/z1.urdf")
    assert set(tree.gripper_joints) == {"jointGripper"}
    g = resolve_group(tree, None)
    assert g.joints == [f"joint{i}" for i in range(1, 7)]
    assert g.tip_links == ["gripperStator"]


def test_so101_default_group_ends_at_the_wrist_not_the_jaw():
    # SO-101: the wrist roll's child is named "gripper_link" (it turns 5.6 rad: an arm joint);
    # the jaw below it is the single gripper joint.
    tree = _tree("so_arm_description/urdf/so101.urdf")
    assert set(tree.gripper_joints) == {"gripper"}
    g = resolve_group(tree, None)
    assert g.joints == ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"]
    assert g.tip_links == ["gripper_link"]
    robot = armopt.Robot.from_urdf(_erd() / "so_arm_description/urdf/so101.urdf", package_dirs=_erd())
    assert robot.n == 5 and robot.tip_link == "gripper_link"
    # The jaw is held (at 0) and its link still collides.
    assert robot.fixed_joints == {"gripper": 0.0}
    assert "moving_jaw_so101_v1_link" in armopt.CollisionChecker(robot, armopt.Scene()).link_names


def test_gripper_rule_keeps_arm_joints_and_finds_fingers():
    # Panda: a mimicked finger pair; UR5, xarm7: no gripper; SO-100's wrist roll on a link named "gripper".
    assert set(_tree("panda_description/urdf/panda.urdf").gripper_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    assert _tree("ur_description/urdf/ur5_robot.urdf").gripper_joints == {}
    assert _tree("xarm_description/urdf/xarm7.urdf").gripper_joints == {}
    so100 = _tree("so_arm_description/urdf/so100.urdf")
    assert set(so100.gripper_joints) == {"gripper"}
    assert resolve_group(so100, None).joints[-1] == "wrist_roll"


SHORT_PRISMATIC = """<robot name="slider_hand">
  <link name="base"/><link name="upper"/><link name="tool"/><link name="pad"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="tool"/><origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="tool"/><child link="pad"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="{stroke}" velocity="0.1" effort="1"/></joint>
</robot>"""


def test_a_short_prismatic_end_joint_is_a_finger_a_long_one_is_an_axis():
    finger = Tree.of(_parse_urdf(SHORT_PRISMATIC.format(stroke=0.04)))
    assert resolve_group(finger, None).joints == ["j1", "j2"]
    axis = Tree.of(_parse_urdf(SHORT_PRISMATIC.format(stroke=0.5)))
    assert resolve_group(axis, None).joints == ["j1", "j2", "slide"]


def test_srdf_of_another_robot_is_refused_naming_the_unknown_names():
    panda_srdf = (_erd() / "panda_description/srdf/panda.srdf").read_text()
    with pytest.raises(armopt.RobotModelError, match=r"does not fit the URDF of robot 'ur5'.*unknown links: .*panda_link") as err:
        armopt.Robot.from_urdf(_erd() / "ur_description/urdf/ur5_robot.urdf", panda_srdf, _erd())
    assert "0 of its" in str(err.value)
    # On the tree alone, without building the robot: the same check.
    tree = _tree("kinova_description/robots/kinova.urdf")
    with pytest.raises(armopt.RobotModelError, match="kinova"):
        resolve_group(tree, Srdf.parse(panda_srdf))


def test_srdf_with_a_stray_entry_warns_and_ignores_it(caplog):
    # z1's own SRDF: its group's <chain> starts at link "base", which z1.urdf does not have.
    tree = _tree("z1_description/urdf/z1.urdf")
    srdf = Srdf.parse((_erd() / "z1_description/srdf/z1.srdf").read_text())
    with caplog.at_level(logging.WARNING, logger="armopt"):
        g = resolve_group(tree, srdf)
    assert "1 unknown links: 'base'" in caplog.text and "z1" in caplog.text
    assert g.name == "end_effector" and g.joints == [f"joint{i}" for i in range(1, 7)]
    # A group named explicitly that has nothing this URDF knows: a clear error.
    bad = Srdf.parse(
        '<robot name="z1"><group name="legs"><joint name="FL_hip"/></group><group name="arm"><joint name="joint1"/></group></robot>'
    )
    with pytest.raises(armopt.RobotModelError, match="'legs' has no movable joint of robot 'z1_description'"):
        resolve_group(tree, bad, group="legs")


def test_srdf_group_joints_are_put_in_tree_order():
    # Talos's SRDF lists arm joints before the torso joint that carries them (as MoveIt allows).
    tree = _tree("talos_data/robots/talos_reduced.urdf")
    srdf = Srdf.parse((_erd() / "talos_data/srdf/talos.srdf").read_text())
    g = resolve_group(tree, srdf, group="l_arm_torso")
    assert g.joints.index("torso_2_joint") < g.joints.index("arm_left_1_joint")
    assert np.all([tree.joints[j].type in ("revolute", "continuous", "prismatic") for j in g.joints])


def test_a_held_jaw_named_like_its_link_is_held_at_its_value():
    # SO-100: the jaw joint and the link it hangs from are both called "gripper"; held (not
    # planned), pinocchio would see the name twice. It is held at the value given.
    path = _erd() / "so_arm_description/urdf/so100.urdf"
    rest = armopt.Robot.from_urdf(path, package_dirs=_erd())
    assert rest.tip_link == "gripper" and rest.fixed_joints == {"gripper": 0.0}
    opened = armopt.Robot.from_urdf(path, package_dirs=_erd(), fixed_joints={"gripper": 0.5})
    A, B = rest.fk(np.zeros(5), "jaw")[:3, :3], opened.fk(np.zeros(5), "jaw")[:3, :3]
    assert np.isclose(np.arccos((np.trace(A.T @ B) - 1) / 2), 0.5, atol=1e-9)


LEGGED_ARM = """<robot name="legged_arm">
  <link name="trunk"><collision><geometry><box size="0.4 0.2 0.1"/></geometry></collision></link>
{limbs}
</robot>"""
LIMB = """  <link name="{s}_1"/><link name="{s}_2"/><link name="{s}_3"/>
  <joint name="{s}_a" type="revolute"><parent link="{parent}"/><child link="{s}_1"/><origin xyz="{x} 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
  <joint name="{s}_b" type="revolute"><parent link="{s}_1"/><child link="{s}_2"/><origin xyz="0 0 -0.2"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
  <joint name="{s}_c" type="revolute"><parent link="{s}_2"/><child link="{s}_3"/><origin xyz="0 0 -0.2"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
"""


def test_srdf_default_is_the_arm_not_a_larger_group_of_legs():
    # b1-z1 as example-robot-data ships it: "whole_body" lists the four legs' 12 joints one by one
    # (not as <group> references), "arm" the arm's 7; the largest group alone would plan the legs.
    limbs = "".join(LIMB.format(s=s, parent="trunk", x=x) for s, x in (("fl", 0.2), ("fr", 0.2), ("hl", -0.2), ("hr", -0.2)))
    limbs += LIMB.format(s="arm", parent="trunk", x=0.0).replace("0 0 -0.2", "0 0 0.2")
    limbs += """  <link name="arm_4"/><joint name="arm_d" type="revolute"><parent link="arm_3"/><child link="arm_4"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
"""  # an arm longer than a leg (z1: 7 joints, a leg 3), shorter than all four legs
    urdf = LEGGED_ARM.format(limbs=limbs)
    legs = "".join(f'<joint name="{s}_{j}"/>' for s in ("fl", "fr", "hl", "hr") for j in "abc")
    srdf = (
        '<robot name="legged_arm">'
        + "".join(f'<group name="{s}_leg"><chain base_link="trunk" tip_link="{s}_3"/></group>' for s in ("fl", "fr"))
        + '<group name="arm"><chain base_link="trunk" tip_link="arm_4"/></group>'
        + f'<group name="whole_body">{legs}</group></robot>'
    )
    robot = armopt.Robot.from_urdf_string(urdf, srdf)
    assert robot.group_name == "arm" and robot.joint_names == ["arm_a", "arm_b", "arm_c", "arm_d"] and robot.tip_link == "arm_4"
    assert armopt.Robot.from_urdf_string(urdf, srdf, group="whole_body").n == 12  # still there to be asked for
    # Every group with several limbs: the largest of them, as before.
    only_legs = srdf.replace('<group name="arm"><chain base_link="trunk" tip_link="arm_4"/></group>', "")
    only_legs = only_legs.replace("_leg", "_pair").replace(
        '<chain base_link="trunk" tip_link="fl_3"/>', '<joint name="fl_a"/><joint name="hl_a"/>'
    )
    only_legs = only_legs.replace('<chain base_link="trunk" tip_link="fr_3"/>', '<joint name="fr_a"/><joint name="hr_a"/>')
    assert armopt.Robot.from_urdf_string(urdf, only_legs).group_name == "whole_body"
    tree = _tree("b1_description/urdf/b1-z1.urdf")
    srdf_b1 = Srdf.parse((_erd() / "b1_description/srdf/b1-z1.srdf").read_bytes().decode("utf-8"))
    g = resolve_group(tree, srdf_b1)
    assert g.name == "arm" and g.joints[:6] == [f"joint{i}" for i in range(1, 7)]

import numpy as np
import pinocchio as pin
import pytest

import armopt
from armopt.collision.robot_geometry import collision_bodies
from armopt.kernels.kinematics import normal_jacobians
from armopt.transforms import so3_log
from tests.conftest import PANDA_DIR


def _dh_modified(a, d, alpha, theta):
    """Craig's modified DH: RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1]])


def test_panda_fk_matches_franka_dh_parameters(panda, rng):
    # Franka's published modified-DH table (a, d, alpha) for joints 1..7 and the flange.
    dh = [
        (0, 0.333, 0),
        (0, 0, -np.pi / 2),
        (0, 0.316, np.pi / 2),
        (0.0825, 0, np.pi / 2),
        (-0.0825, 0.384, -np.pi / 2),
        (0, 0, np.pi / 2),
        (0.088, 0, np.pi / 2),
    ]
    for q in panda.random_configurations(20, rng):
        T = np.eye(4)
        for (a, d, alpha), theta in zip(dh, q):
            T = T @ _dh_modified(a, d, alpha, theta)
        T = T @ _dh_modified(0, 0.107, 0, 0)
        np.testing.assert_allclose(panda.fk(q, "panda_link8"), T, atol=1e-9)


def test_ur5e_fk_matches_standard_dh(ur5e, rng):
    # UR's standard DH table (d, a, alpha); the bundled URDF uses the DH base frame itself.
    d = [0.1625, 0, 0, 0.1333, 0.0997, 0.0996]
    a = [0, -0.425, -0.3922, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    for q in ur5e.random_configurations(20, rng):
        T = np.eye(4)
        for i in range(6):
            ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
            T = T @ np.array([[ct, -st * ca, st * sa, a[i] * ct], [st, ct * ca, -ct * sa, a[i] * st], [0, sa, ca, d[i]], [0, 0, 0, 1]])
        np.testing.assert_allclose(ur5e.fk(q, "ur_wrist_3_link")[:3, 3], T[:3, 3], atol=1e-6)


def _fd_jacobian(robot, q, frame, h=1e-6):
    J = np.zeros((6, robot.n))
    T0 = robot.fk(q, frame)
    for i in range(robot.n):
        dq = np.zeros(robot.n)
        dq[i] = h
        Tp, Tm = robot.fk(q + dq, frame), robot.fk(q - dq, frame)
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        J[3:, i] = (so3_log(Tp[:3, :3] @ T0[:3, :3].T) - so3_log(Tm[:3, :3] @ T0[:3, :3].T)) / (2 * h)
    return J


@pytest.mark.parametrize("name", ["panda", "iiwa", "ur5e"])
def test_jacobian_matches_finite_differences(name, request, rng):
    robot = request.getfixturevalue(name)
    for q in robot.random_configurations(5, rng):
        np.testing.assert_allclose(robot.jacobian(q), _fd_jacobian(robot, q, None), atol=1e-6)


def test_point_jacobian_matches_finite_differences(panda, rng):
    chain = panda.chain
    link = collision_bodies(panda)[-3]
    local = np.array([0.03, -0.02, 0.05])
    q = panda.random_configurations(1, rng)
    h = 1e-6

    def point(qq):
        T = chain.frame_poses(qq, np.array([link.frame_id]))[0, 0]
        return T[:3, :3] @ local + T[:3, 3]

    Tj = chain.joint_poses(q)
    J = chain.point_jacobian(Tj, link.joint, point(q)[None])[0, :3]
    fd = np.stack([(point(q + h * e) - point(q - h * e)) / (2 * h) for e in np.eye(panda.n)], axis=1)
    np.testing.assert_allclose(J, fd, atol=1e-7)


MIXED_URDF = """<?xml version="1.0"?>
<robot name="mixed">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="side"/>
  <joint name="spin" type="continuous"><parent link="base"/><child link="a"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/><limit velocity="2" effort="1"/></joint>
  <joint name="lift" type="prismatic"><parent link="a"/><child link="b"/><origin xyz="0.2 0 0" rpy="0.3 0 0"/><axis xyz="0 0.6 0.8"/><limit lower="-0.2" upper="0.5" velocity="0.5" effort="1"/></joint>
  <joint name="tilt" type="revolute"><parent link="b"/><child link="c"/><origin xyz="0 0.1 0.2" rpy="0 0.5 0.2"/><axis xyz="1 1 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="side_joint" type="revolute"><parent link="a"/><child link="side"/><axis xyz="1 0 0"/><limit lower="0.2" upper="1" velocity="1" effort="1"/></joint>
</robot>
"""


def test_continuous_prismatic_and_unaligned_axes(rng):
    robot = armopt.Robot.from_urdf_string(MIXED_URDF, tip_link="c")
    assert robot.joint_names == ["spin", "lift", "tilt"]  # side_joint is off the chain: held fixed
    np.testing.assert_allclose(robot.lower, [-2 * np.pi, -0.2, -2])
    Q = robot.random_configurations(10, rng)
    for q in Q:
        np.testing.assert_allclose(robot.jacobian(q), _fd_jacobian(robot, q, None), atol=1e-6)
    np.testing.assert_allclose(robot.fk(Q), np.array([robot.fk(q) for q in Q]), atol=1e-12)
    # The held joint sits at 0 clipped into its limits (0.2): its link is turned 0.2 rad about x.
    assert robot.fixed_joints == {"side_joint": 0.2}
    full = pin.buildModelFromXML(MIXED_URDF)
    assert "side_joint" in list(full.names) and "side_joint" not in list(robot.model.names)
    R = robot.fk(np.zeros(3), "side")[:3, :3]
    np.testing.assert_allclose(R, pin.rpy.rpyToMatrix(0.2, 0.0, 0.0), atol=1e-12)


@pytest.mark.parametrize("which", ["panda", "mixed"])
def test_normal_jacobians_match_finite_differences(which, request, rng):
    """The compiled nᵀ J_v the collision rows use: the derivative of n · p(q) for points rigidly on
    joint frames (every joint of the chain, several configurations at once; the world: zeros),
    on the Panda and on a chain with a continuous, a prismatic and an unaligned revolute joint."""
    robot = request.getfixturevalue("panda") if which == "panda" else armopt.Robot.from_urdf_string(MIXED_URDF, tip_link="c")
    chain, n = robot.chain, robot.n
    Q = robot.random_configurations(3, rng)
    joints = np.array([-1, *range(n)] * len(Q), dtype=np.int64)
    waypoint = np.repeat(np.arange(len(Q)), n + 1)
    local = rng.normal(size=(len(joints), 3)) * 0.1
    normals = rng.normal(size=(len(joints), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)

    def points(QQ):
        Tj = chain.joint_poses(QQ)
        out = local.copy()
        for r, (t, j) in enumerate(zip(waypoint, joints)):
            if j >= 0:
                out[r] = Tj[t, j, :3, :3] @ local[r] + Tj[t, j, :3, 3]
        return out

    out = np.empty((len(joints), n))
    normal_jacobians(chain.joint_poses(Q), chain.kernel_arrays, waypoint, joints, points(Q), normals, out)
    h = 1e-6
    fd = np.empty_like(out)
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        fd[:, i] = np.sum(normals * (points(Q + e) - points(Q - e)), axis=1) / (2 * h)
    np.testing.assert_allclose(out, fd, atol=1e-7)
    assert np.all(out[joints < 0] == 0.0)


def test_planning_group_defaults_and_subchain(panda):
    # The SRDF's largest group, panda_arm: its chain ends at the flange, panda_link8.
    assert panda.group_name == "panda_arm"
    assert panda.base_link == "panda_link0"
    assert panda.tip_link == "panda_link8"
    assert panda.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    # Without an SRDF: down to where the tree branches (the hand holds fingers and frames).
    bare = armopt.Robot.from_urdf(PANDA_DIR / "panda.urdf", package_dirs=PANDA_DIR)
    assert bare.joint_names == panda.joint_names and bare.tip_link == "panda_hand"
    sub = armopt.Robot.from_urdf(PANDA_DIR / "panda.urdf", package_dirs=[PANDA_DIR], tip_link="panda_link4")
    assert sub.joint_names == [f"panda_joint{i}" for i in range(1, 5)]


def test_limits_named_states_and_disabled_pairs(panda):
    np.testing.assert_allclose(panda.lower[:2], [-2.9671, -1.8326])
    np.testing.assert_allclose(panda.velocity_limits[-1], 2.871)
    np.testing.assert_allclose(panda.acceleration_limits, armopt.robot.DEFAULT_ACCELERATION_SCALE * panda.velocity_limits)
    np.testing.assert_allclose(panda.named_states["ready"], [0, -0.785, 0, -2.356, 0, 1.571, 0.785])
    assert ("panda_link0", "panda_link1") in panda.disabled_collision_pairs


def test_acceleration_limits_are_settable_and_checked(iiwa):
    robot = armopt.Robot.from_urdf(*armopt.assets.robot_paths("iiwa14"))
    robot.acceleration_limits = 3.0
    np.testing.assert_allclose(robot.acceleration_limits, 3.0)
    for bad in (0.0, -1.0, [1.0] * 3, float("nan")):
        with pytest.raises(armopt.InvalidInputError, match="acceleration_limits"):
            robot.acceleration_limits = bad


def test_bad_configurations_raise_clear_errors(panda):
    with pytest.raises(armopt.InvalidInputError, match="7 joint values"):
        panda.fk(np.zeros(6))
    with pytest.raises(armopt.InvalidInputError, match="NaN"):
        panda.fk([0, 0, 0, np.nan, 0, 0, 0])
    with pytest.raises(armopt.UnknownNameError, match="panda_hand") as err:
        panda.fk(np.zeros(7), "panda_hnd")
    assert "panda_hand" in err.value.known
    for bad in ("abc", ["a"] * 7, [0, 0, 0, {}, 0, 0, 0]):  # not numbers: a typed error, not numpy's ValueError
        with pytest.raises(armopt.InvalidInputError, match="7 numbers"):
            panda.fk(bad)


def test_malformed_urdf_and_unknown_links():
    with pytest.raises(armopt.RobotModelError, match="malformed URDF"):
        armopt.Robot.from_urdf_string("<robot name='x'><link name='a'>")
    with pytest.raises(armopt.RobotModelError, match="cannot read"):
        armopt.Robot.from_urdf("/nonexistent/robot.urdf")
    with pytest.raises(armopt.UnknownNameError, match="known links"):
        armopt.Robot.from_urdf_string(MIXED_URDF, tip_link="nope")
    with pytest.raises(armopt.RobotModelError, match="not an ancestor"):
        armopt.Robot.from_urdf_string(MIXED_URDF, base_link="side", tip_link="c")


def test_mesh_paths_never_leave_their_roots(tmp_path):
    outside = tmp_path / "secret.stl"
    outside.write_text("solid x\nendsolid x\n")
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    urdf = MIXED_URDF.replace(
        '<link name="c"/>',
        '<link name="c"><collision><geometry><mesh filename="package://pkg/../secret.stl"/></geometry></collision></link>',
    )
    with pytest.raises(armopt.RobotModelError, match="not found inside the allowed roots"):
        armopt.Robot.from_urdf_string(urdf, package_dirs=[pkg], tip_link="c")


def test_meshes_resolve_through_package_dirs(panda):
    links = {c.link for c in collision_bodies(panda)}
    assert {"panda_link0", "panda_link7", "panda_hand", "panda_leftfinger"} <= links
    for c in collision_bodies(panda):
        g = c.geometry
        assert len(g.reduced_vertices) <= 16 and g.reduced_margin >= 0
        # The slab spheres cover every hull vertex.
        d = np.linalg.norm(g.vertices[:, None] - g.sphere_centers[None], axis=2) - g.sphere_radii
        assert np.all(d.min(axis=1) <= 1e-9)

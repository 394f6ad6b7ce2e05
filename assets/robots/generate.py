"""Writes the bundled arms' URDF/SRDF files from published kinematic parameters and limits.

Run ``python assets/robots/generate.py`` to regenerate; ``tests/test_assets.py`` checks that the
committed files are what this script writes. Collision and visual geometry are primitives
(cylinders and spheres between joint centres) made for armopt, not the vendors' meshes.

* ``iiwa14``: 7-DOF, after KUKA's LBR iiwa 14 R820 data (d1 = 0.36, d3 = 0.42, d5 = 0.40,
  d7 = 0.126 m; limits ±170/±120/±170/±120/±170/±120/±175°; 85/85/100/75/130/135/135 °/s).
* ``ur5e``: 6-DOF, after Universal Robots' UR5e DH parameters (d1 = 0.1625, a2 = −0.425,
  a3 = −0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 m; ±360° except the elbow ±180°; 180 °/s).

Inertial parameters and ``effort`` limits (what torque-limited timing and the tracking gains need):

* ``iiwa14``: masses, centres of mass and inertias of links 0–7 and the efforts 320/320/176/176/110/
  40/40 N·m from Drake's ``iiwa14_no_collision.urdf`` (github.com/RobotLocomotion/models,
  ``iiwa_description/urdf``, commit 4723170e), itself after KUKA's CAD data. Drake's link frames are
  turned against ours (ours are world-aligned at q = 0): each inertial is re-expressed in our frame
  through the rotation of Drake's frame at q = 0, composed from Drake's joint ``rpy`` below (and the
  script checks that the joint axes and offsets then agree with ours).
* ``ur5e``: Universal Robots' masses 3.761/8.058/2.846/1.37/1.3/0.365 kg and centres of mass (UR's
  "DH parameters for calculations of kinematics and dynamics"), the cylinder-approximation inertias
  and the efforts 150/150/150/28/28/28 N·m, as in ``config/ur5e/physical_parameters.yaml`` and
  ``joint_limits.yaml`` of github.com/UniversalRobots/Universal_Robots_ROS2_Description (commit
  2221ec0f); our UR link frames are that description's.
* The grippers carry no mass here (pass a payload to the timing for a tool or a part).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEG = np.pi / 180


def _rpy_z_to(v: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw that turns +z onto direction v."""
    v = v / np.linalg.norm(v)
    pitch = np.arctan2(np.hypot(v[0], v[1]), v[2])
    yaw = np.arctan2(v[1], v[0])
    return 0.0, float(pitch), float(yaw)


def _f(x: float) -> str:
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _vec(v) -> str:
    return " ".join(_f(float(x)) for x in v)


def _cylinder(a, b, radius: float) -> str:
    a, b = np.asarray(a, float), np.asarray(b, float)
    mid, length = (a + b) / 2, float(np.linalg.norm(b - a))
    rpy = _rpy_z_to(b - a) if length > 1e-9 else (0.0, 0.0, 0.0)
    return f'<origin xyz="{_vec(mid)}" rpy="{_vec(rpy)}"/><geometry><cylinder radius="{_f(radius)}" length="{_f(max(length, 1e-3))}"/></geometry>'


def _sphere(c, radius: float) -> str:
    return f'<origin xyz="{_vec(c)}" rpy="0 0 0"/><geometry><sphere radius="{_f(radius)}"/></geometry>'


def _inertial(mass: float, xyz, rpy, diag) -> str:
    """A URDF <inertial>: mass [kg], centre of mass [m] and principal-axes rpy in the link frame, inertia diagonal [kg·m²]."""
    return (
        f'    <inertial><origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/><mass value="{_f(mass)}"/>'
        f'<inertia ixx="{_f(diag[0])}" ixy="0" ixz="0" iyy="{_f(diag[1])}" iyz="0" izz="{_f(diag[2])}"/></inertial>'
    )


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    pitch = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    return float(np.arctan2(R[2, 1], R[2, 2])), pitch, float(np.arctan2(R[1, 0], R[0, 0]))


def _link(name: str, pieces: list[str], color: str, inertial: str | None = None) -> str:
    out = [f'  <link name="{name}">']
    if inertial is not None:
        out.append(inertial)
    for p in pieces:
        out.append(f'    <visual>{p}<material name="{color}"/></visual>')
        out.append(f"    <collision>{p}</collision>")
    out.append("  </link>")
    return "\n".join(out)


def _joint(
    name, parent, child, xyz, rpy=(0, 0, 0), axis=(0, 0, 1), lower=None, upper=None, velocity=None, kind="revolute", effort=100.0
) -> str:
    s = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    s += f'    <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>\n'
    if kind != "fixed":
        s += f'    <axis xyz="{_vec(axis)}"/>\n'
        s += f'    <limit lower="{_f(lower)}" upper="{_f(upper)}" velocity="{_f(velocity)}" effort="{_f(effort)}"/>\n'
    return s + "  </joint>"


def _materials() -> str:
    return '  <material name="grey"><color rgba="0.75 0.75 0.78 1"/></material>\n  <material name="orange"><color rgba="0.95 0.45 0.1 1"/></material>\n  <material name="dark"><color rgba="0.2 0.2 0.22 1"/></material>'


# Drake's iiwa14_no_collision.urdf (RobotLocomotion/models 4723170e): joint origin rpy of joints 1–7,
# their offsets in the parent frame, and per link 0–7 (mass [kg], centre of mass [m], inertia
# diagonal [kg·m²]) in Drake's link frames; the efforts [N·m].
_IIWA_DRAKE_RPY = [
    (0, 0, 0),
    (np.pi / 2, 0, np.pi),
    (np.pi / 2, 0, np.pi),
    (np.pi / 2, 0, 0),
    (-np.pi / 2, np.pi, 0),
    (np.pi / 2, 0, 0),
    (-np.pi / 2, np.pi, 0),
]
_IIWA_DRAKE_XYZ = [(0, 0, 0.1575), (0, 0, 0.2025), (0, 0.2045, 0), (0, 0, 0.2155), (0, 0.1845, 0), (0, 0, 0.2155), (0, 0.081, 0)]
_IIWA_INERTIA = [
    (5.0, (-0.1, 0, 0.07), (0.05, 0.06, 0.03)),
    (5.76, (0, -0.03, 0.12), (0.033, 0.0333, 0.0123)),
    (6.35, (0.0003, 0.059, 0.042), (0.0305, 0.011, 0.0304)),
    (3.5, (0, 0.03, 0.13), (0.025, 0.0238, 0.0076)),
    (3.5, (0, 0.067, 0.034), (0.017, 0.006, 0.0164)),
    (3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449)),
    (1.8, (0, 0.0006, 0.0004), (0.0049, 0.0047, 0.0036)),
    (1.2, (0, 0, 0.02), (0.001, 0.001, 0.001)),
]
_IIWA_EFFORT = [320, 320, 176, 176, 110, 40, 40]


def _iiwa_inertials(offsets: list[float], axes: list[tuple[int, int, int]]) -> list[str]:
    """Drake's inertials re-expressed in our world-aligned link frames (checked against our axes and offsets)."""
    R = np.eye(3)
    frames = [R]
    for i, (rpy, xyz) in enumerate(zip(_IIWA_DRAKE_RPY, _IIWA_DRAKE_XYZ)):
        step = R @ np.asarray(xyz, float)
        if not np.allclose(step, (0, 0, offsets[i]), atol=1e-9):
            raise RuntimeError(f"Drake's joint {i + 1} offset {step} differs from ours")
        R = R @ _rpy_matrix(rpy)
        if not np.allclose(R[:, 2], axes[i], atol=1e-9):
            raise RuntimeError(f"Drake's joint {i + 1} axis {R[:, 2]} differs from ours {axes[i]}")
        frames.append(R)
    return [_inertial(m, Rl @ np.asarray(com, float), _matrix_rpy(Rl), diag) for Rl, (m, com, diag) in zip(frames, _IIWA_INERTIA)]


def iiwa14() -> tuple[str, str]:
    # Joint frames are world-aligned at q = 0 (arm straight up); offsets between successive joints.
    offsets = [0.1575, 0.2025, 0.2045, 0.2155, 0.1845, 0.2155, 0.081]
    axes = [(0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1)]
    lim = [170, 120, 170, 120, 170, 120, 175]
    vel = [85, 85, 100, 75, 130, 135, 135]
    radii = [0.08, 0.075, 0.07, 0.07, 0.065, 0.06, 0.055, 0.045]
    parts = [
        '<?xml version="1.0"?>\n<!-- generated by assets/robots/generate.py: 7-DOF arm after the KUKA LBR iiwa 14 R820 -->\n<robot name="iiwa14">',
        _materials(),
    ]
    # link_0 is the base: from the floor to joint 1.
    inertials = _iiwa_inertials(offsets, axes)
    parts.append(_link("iiwa_link_0", [_cylinder((0, 0, 0), (0, 0, offsets[0]), radii[0])], "dark", inertials[0]))
    for i in range(7):
        nxt = offsets[i + 1] if i + 1 < 7 else 0.045
        pieces = [_cylinder((0, 0, 0), (0, 0, nxt), radii[i + 1])]
        if i < 6:
            pieces.append(_sphere((0, 0, nxt), radii[i + 1] + 0.005))
        parts.append(_link(f"iiwa_link_{i + 1}", pieces, "orange" if i % 2 == 0 else "grey", inertials[i + 1]))
    # A simple parallel gripper and the tool centre point 0.12 m past the flange.
    parts.append(
        _link(
            "iiwa_gripper",
            [
                '<origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><box size="0.05 0.14 0.06"/></geometry>',
                '<origin xyz="0 0.05 0.09" rpy="0 0 0"/><geometry><box size="0.02 0.02 0.06"/></geometry>',
                '<origin xyz="0 -0.05 0.09" rpy="0 0 0"/><geometry><box size="0.02 0.02 0.06"/></geometry>',
            ],
            "dark",
        )
    )
    parts.append('  <link name="iiwa_tcp"/>')
    for i in range(7):
        parts.append(
            _joint(
                f"iiwa_joint_{i + 1}",
                f"iiwa_link_{i}",
                f"iiwa_link_{i + 1}",
                (0, 0, offsets[i]),
                axis=axes[i],
                lower=-lim[i] * DEG,
                upper=lim[i] * DEG,
                velocity=vel[i] * DEG,
                effort=_IIWA_EFFORT[i],
            )
        )
    parts.append(_joint("iiwa_flange", "iiwa_link_7", "iiwa_gripper", (0, 0, 0.045), kind="fixed"))
    parts.append(_joint("iiwa_tcp_joint", "iiwa_gripper", "iiwa_tcp", (0, 0, 0.12), kind="fixed"))
    parts.append("</robot>\n")
    srdf = _srdf(
        "iiwa14",
        "iiwa_link_0",
        "iiwa_tcp",
        [f"iiwa_joint_{i + 1}" for i in range(7)],
        {"home": [0, 0, 0, 0, 0, 0, 0], "ready": [0, 0.6, 0, -1.5, 0, 1.0, 0], "side": [1.2, 0.5, 0, -1.6, 0, 1.0, 0]},
        [("iiwa_link_5", "iiwa_link_7"), ("iiwa_link_6", "iiwa_gripper")],
    )
    return "\n".join(parts), srdf


# Universal_Robots_ROS2_Description (2221ec0f) config/ur5e/physical_parameters.yaml: per link
# (mass [kg], centre of mass [m], inertia rpy, inertia diagonal [kg·m²]); the base is the macro's
# cylinder of radius 0.06 m, length 0.05 m. Efforts from joint_limits.yaml [N·m].
_UR_BASE = (4.0 * (3 * 0.06**2 + 0.05**2) / 12, 4.0 * (3 * 0.06**2 + 0.05**2) / 12, 4.0 * 0.06**2 / 2)
_UR_INERTIA = {
    "ur_base_link": (4.0, (0, 0, 0), (0, 0, 0), _UR_BASE),
    "ur_shoulder_link": (3.761, (0, -0.00193, -0.02561), (0, 0, 0), (0.0102675, 0.0102675, 0.00666)),
    "ur_upper_arm_link": (8.058, (-0.2125, 0, 0.11336), (0, np.pi / 2, 0), (0.133885835416667, 0.133885835416667, 0.0151074)),
    "ur_forearm_link": (2.846, (-0.2422, 0, 0.0265), (0, np.pi / 2, 0), (0.031209367583333, 0.031209367583333, 0.004095)),
    "ur_wrist_1_link": (1.37, (0, -0.01634, -0.0018), (0, 0, 0), (0.0025599, 0.0025599, 0.0021942)),
    "ur_wrist_2_link": (1.3, (0, 0.01634, -0.0018), (0, 0, 0), (0.0025599, 0.0025599, 0.0021942)),
    "ur_wrist_3_link": (0.365, (0, 0, -0.001159), (0, 0, 0), (9.890414e-05, 9.890414e-05, 0.000132117)),
}
_UR_EFFORT = {"shoulder_pan": 150, "shoulder_lift": 150, "elbow": 150, "wrist_1": 28, "wrist_2": 28, "wrist_3": 28}


def _ur_inertial(link: str) -> str:
    m, com, rpy, diag = _UR_INERTIA[link]
    return _inertial(m, com, rpy, diag)


def ur5e() -> tuple[str, str]:
    pi = np.pi
    parts = [
        '<?xml version="1.0"?>\n<!-- generated by assets/robots/generate.py: 6-DOF arm after the Universal Robots UR5e -->\n<robot name="ur5e">',
        _materials(),
    ]
    # Links, each in its own frame (the UR convention: shoulder lift/elbow/wrist 1 axes are the link frames' z).
    parts.append(_link("ur_base_link", [_cylinder((0, 0, 0), (0, 0, 0.09), 0.075)], "dark", _ur_inertial("ur_base_link")))
    parts.append(_link("ur_shoulder_link", [_cylinder((0, 0, -0.07), (0, 0, 0.06), 0.06)], "grey", _ur_inertial("ur_shoulder_link")))
    parts.append(
        _link(
            "ur_upper_arm_link",
            [
                _cylinder((0, 0, 0.135), (0, 0, 0.135), 0.06),
                _cylinder((0, 0, 0.138), (-0.425, 0, 0.138), 0.054),
                _cylinder((-0.425, 0, 0.08), (-0.425, 0, 0.19), 0.06),
            ],
            "grey",
            _ur_inertial("ur_upper_arm_link"),
        )
    )
    parts.append(
        _link(
            "ur_forearm_link",
            [_cylinder((0, 0, 0.02), (-0.3922, 0, 0.02), 0.045), _cylinder((-0.3922, 0, 0.07), (-0.3922, 0, 0.15), 0.045)],
            "grey",
            _ur_inertial("ur_forearm_link"),
        )
    )
    parts.append(_link("ur_wrist_1_link", [_cylinder((0, 0, -0.06), (0, -0.127, 0), 0.045)], "grey", _ur_inertial("ur_wrist_1_link")))
    parts.append(_link("ur_wrist_2_link", [_cylinder((0, 0, -0.06), (0, 0.0996, 0), 0.045)], "grey", _ur_inertial("ur_wrist_2_link")))
    parts.append(_link("ur_wrist_3_link", [_cylinder((0, 0, -0.03), (0, 0, 0.0), 0.045)], "dark", _ur_inertial("ur_wrist_3_link")))
    parts.append(_link("ur_gripper", ['<origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><box size="0.05 0.12 0.06"/></geometry>'], "dark"))
    parts.append('  <link name="ur_tcp"/>')
    v = pi  # 180 °/s
    parts.append(
        _joint(
            "ur_shoulder_pan_joint",
            "ur_base_link",
            "ur_shoulder_link",
            (0, 0, 0.1625),
            lower=-2 * pi,
            upper=2 * pi,
            velocity=v,
            effort=_UR_EFFORT["shoulder_pan"],
        )
    )
    parts.append(
        _joint(
            "ur_shoulder_lift_joint",
            "ur_shoulder_link",
            "ur_upper_arm_link",
            (0, 0, 0),
            rpy=(pi / 2, 0, 0),
            lower=-2 * pi,
            upper=2 * pi,
            velocity=v,
            effort=_UR_EFFORT["shoulder_lift"],
        )
    )
    parts.append(
        _joint(
            "ur_elbow_joint",
            "ur_upper_arm_link",
            "ur_forearm_link",
            (-0.425, 0, 0),
            lower=-pi,
            upper=pi,
            velocity=v,
            effort=_UR_EFFORT["elbow"],
        )
    )
    parts.append(
        _joint(
            "ur_wrist_1_joint",
            "ur_forearm_link",
            "ur_wrist_1_link",
            (-0.3922, 0, 0.1333),
            lower=-2 * pi,
            upper=2 * pi,
            velocity=v,
            effort=_UR_EFFORT["wrist_1"],
        )
    )
    parts.append(
        _joint(
            "ur_wrist_2_joint",
            "ur_wrist_1_link",
            "ur_wrist_2_link",
            (0, -0.0997, 0),
            rpy=(pi / 2, 0, 0),
            lower=-2 * pi,
            upper=2 * pi,
            velocity=v,
            effort=_UR_EFFORT["wrist_2"],
        )
    )
    parts.append(
        _joint(
            "ur_wrist_3_joint",
            "ur_wrist_2_link",
            "ur_wrist_3_link",
            (0, 0.0996, 0),
            rpy=(pi / 2, pi, pi),
            lower=-2 * pi,
            upper=2 * pi,
            velocity=v,
            effort=_UR_EFFORT["wrist_3"],
        )
    )
    parts.append(_joint("ur_flange", "ur_wrist_3_link", "ur_gripper", (0, 0, 0), kind="fixed"))
    parts.append(_joint("ur_tcp_joint", "ur_gripper", "ur_tcp", (0, 0, 0.12), kind="fixed"))
    parts.append("</robot>\n")
    srdf = _srdf(
        "ur5e",
        "ur_base_link",
        "ur_tcp",
        ["ur_shoulder_pan_joint", "ur_shoulder_lift_joint", "ur_elbow_joint", "ur_wrist_1_joint", "ur_wrist_2_joint", "ur_wrist_3_joint"],
        {"home": [0, -1.57, 0, -1.57, 0, 0], "ready": [0, -1.9, 1.6, -1.27, -1.57, 0]},
        [("ur_wrist_1_link", "ur_wrist_3_link"), ("ur_wrist_1_link", "ur_gripper"), ("ur_forearm_link", "ur_wrist_2_link")],
    )
    return "\n".join(parts), srdf


def _srdf(name: str, base: str, tip: str, joints: list[str], states: dict[str, list[float]], disabled: list[tuple[str, str]]) -> str:
    out = [
        f'<?xml version="1.0"?>\n<!-- generated by assets/robots/generate.py -->\n<robot name="{name}">',
        f'  <group name="arm"><chain base_link="{base}" tip_link="{tip}"/></group>',
    ]
    for sname, values in states.items():
        out.append(f'  <group_state name="{sname}" group="arm">')
        out.extend(f'    <joint name="{j}" value="{_f(v)}"/>' for j, v in zip(joints, values))
        out.append("  </group_state>")
    out.extend(f'  <disable_collisions link1="{a}" link2="{b}" reason="Never"/>' for a, b in disabled)
    out.append("</robot>\n")
    return "\n".join(out)


ROBOTS = {"iiwa14": iiwa14, "ur5e": ur5e}


def write(root: Path = HERE) -> None:
    for name, make in ROBOTS.items():
        urdf, srdf = make()
        (root / name).mkdir(parents=True, exist_ok=True)
        (root / name / f"{name}.urdf").write_text(urdf)
        (root / name / f"{name}.srdf").write_text(srdf)


if __name__ == "__main__":
    write()

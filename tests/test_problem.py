import json
import os

import numpy as np
import pytest

import armopt


def test_load_problem_fields(dev_problem_files):
    f = dev_problem_files[0]
    raw = json.loads(f.read_text())
    p = armopt.load_problem(f)
    assert p.id == raw["id"]
    np.testing.assert_allclose(p.start, raw["start"])
    np.testing.assert_allclose(p.goal_joints, raw["goal"]["joints"])
    assert p.goal_pose.frame == "panda_grasptarget"
    T = p.robot.fk(p.goal_joints, p.goal_pose.frame)
    np.testing.assert_allclose(T[:3, 3], p.goal_pose.position, atol=1e-6)
    # Robots are cached by path: every problem shares one Robot.
    assert armopt.load_problem(dev_problem_files[-1]).robot is p.robot


def test_joint_names_reorder_values(tmp_path, dev_problem_files):
    raw = json.loads(dev_problem_files[0].read_text())
    order = list(reversed(range(7)))
    raw["joint_names"] = [raw["joint_names"][i] for i in order]
    raw["start"] = [raw["start"][i] for i in order]
    raw["goal"]["joints"] = [raw["goal"]["joints"][i] for i in order]
    p = armopt.problem.problem_from_dict(raw, root=dev_problem_files[0].parents[3])
    np.testing.assert_allclose(p.start, armopt.load_problem(dev_problem_files[0]).start)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("start"), "missing 'start'"),
        (lambda d: d.update(goal={"nothing": 1}), "'goal' must hold"),
        (lambda d: d.update(start=[0.0] * 6), "6 values for 7 joint_names"),
        (lambda d: d["goal"]["pose"].update(frame="nope"), "unknown frame 'nope'"),
        (lambda d: d.update(obstacles=[{"shape": "cone"}]), "shape must be one of"),
        (lambda d: d.update(joint_names=[f"nope{i}" for i in range(7)]), "unknown joint"),
        (lambda d: d.update(joint_names=["panda_joint1"] * 7), "more than once"),
    ],
)
def test_bad_problem_files(tmp_path, dev_problem_files, edit, message):
    raw = json.loads(dev_problem_files[0].read_text())
    edit(raw)
    with pytest.raises(armopt.ArmoptError, match=message):
        armopt.problem.problem_from_dict(raw, root=dev_problem_files[0].parents[3])


def test_unreadable_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(armopt.ProblemFileError, match="cannot read problem"):
        armopt.load_problem(bad)


def test_load_robot_cache_follows_the_files(tmp_path, monkeypatch):
    urdf, srdf = armopt.assets.robot_paths("ur5e")
    copy = tmp_path / "ur5e.urdf"
    copy.write_text(urdf.read_text())
    first = armopt.load_robot(copy, srdf, [urdf.parent])
    monkeypatch.chdir(tmp_path)
    assert armopt.load_robot("ur5e.urdf", str(srdf), [str(urdf.parent)]) is first  # another spelling, same files
    stat = copy.stat()
    copy.write_text(urdf.read_text().replace('name="ur5e"', 'name="ur5e_edited"', 1))
    os.utime(copy, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    second = armopt.load_robot(copy, srdf, [urdf.parent])
    assert second is not first and second.name != first.name

import importlib.util

import numpy as np
import pytest

import armopt
from armopt.assets import ASSETS_DIR, bundled_robots, bundled_scenes, scene_path


def test_generated_robot_files_are_up_to_date(tmp_path):
    spec = importlib.util.spec_from_file_location("generate", ASSETS_DIR / "robots" / "generate.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    gen.write(tmp_path)
    for name in gen.ROBOTS:
        for ext in ("urdf", "srdf"):
            assert (tmp_path / name / f"{name}.{ext}").read_text() == (ASSETS_DIR / "robots" / name / f"{name}.{ext}").read_text()


def test_bundled_robots_are_a_7_and_a_6_dof_arm():
    assert set(bundled_robots()) >= {"iiwa14", "ur5e"}
    dofs = {armopt.load_robot(*armopt.assets.robot_paths(n)).n for n in ("iiwa14", "ur5e")}
    assert dofs == {6, 7}


@pytest.mark.parametrize("name", ["table", "shelf", "ur5e_table"])
def test_example_scenes_are_valid_problems(name):
    assert name in bundled_scenes()
    p = armopt.load_problem(scene_path(name))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    for q in (p.start, p.goal_joints):
        assert p.robot.within_limits(q) and not checker.in_collision(q)
    T = p.robot.fk(p.goal_joints, p.goal_pose.frame)
    np.testing.assert_allclose(T[:3, 3], p.goal_pose.position, atol=1e-5)
    # The straight line is blocked, so a planner has something to do.
    assert checker.path_in_collision(np.vstack([p.start, p.goal_joints]))


def test_unknown_bundled_names():
    with pytest.raises(armopt.UnknownNameError, match="iiwa14"):
        armopt.assets.robot_paths("kuka")

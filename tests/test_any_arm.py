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

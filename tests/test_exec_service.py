"""Jerk- and torque-limited timing over HTTP (/v1/timing and the plan request's options)."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

import armopt
from armopt.timing import default_jerk_limits
from tests.test_service import running_server


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("exec") / "data") as (url, _):
        yield url


def _post(base, path, body):
    return httpx.post(base + path, json=body, timeout=120)


def test_timing_endpoint_jerk_and_torque(base):
    W = [[0.0] * 7, [0.3, 0.5, 0.0, -1.0, 0.0, 0.8, 0.0], [0.6, 0.4, 0.2, -1.4, 0.1, 1.0, 0.3]]
    r = _post(base, "/v1/timing", {"robot": "iiwa14", "waypoints": W, "method": "jerk_limited", "sample_period": 0.001})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["max_violation"] == 0.0 and len(out["jmax"]) == 7
    robot = armopt.load_robot(*armopt.assets.robot_paths("iiwa14"))
    jerks = np.asarray(out["samples"]["jerks"])
    assert np.all(np.abs(jerks) <= default_jerk_limits(robot.acceleration_limits) * (1 + 1e-9))
    payload = {"mass": 4.0, "com": [0.0, 0.0, 0.05]}
    r = _post(
        base, "/v1/timing", {"robot": "iiwa14", "waypoints": W, "method": "torque_limited", "payload": payload, "sample_period": 0.001}
    )
    assert r.status_code == 200, r.text
    efforts = np.abs(np.asarray(r.json()["samples"]["efforts"]))
    assert np.all(efforts <= np.array([320, 320, 176, 176, 110, 40, 40]))
    r = _post(base, "/v1/timing", {"waypoints": W, "vmax": 1.0, "amax": 1.0, "method": "torque_limited"})
    assert r.status_code == 422 and "needs 'robot'" in r.text
    r = _post(base, "/v1/timing", {"waypoints": W, "vmax": 1.0, "amax": 1.0, "method": "jerk_limited", "jmax": -1})
    assert r.status_code == 422 and "jmax" in r.text


def test_plan_request_takes_the_new_timings(base):
    p = armopt.load_problem(armopt.assets.scene_path("table"))
    body = {"robot": "iiwa14", "start": p.start.tolist(), "goal": {"joints": p.goal_joints.tolist()}, "obstacles": p.scene.to_obstacles()}
    for method, extra in (("jerk_limited", {"jerk_limits": 50.0}), ("torque_limited", {"payload": {"mass": 2.0}})):
        r = _post(base, "/v1/plan", {**body, "options": {"time_parameterization": method, **extra}})
        assert r.status_code == 200, r.text
        out = r.json()
        assert out["success"] and out["diagnostics"]["timing"].startswith(method), out["message"]
        traj = armopt.schema.load(armopt.TimedTrajectory, out["trajectory"])
        assert traj.max_violation(p.robot.velocity_limits, p.robot.acceleration_limits, 50.0 if method == "jerk_limited" else None) == 0.0

"""The one typed boundary (armopt.schema): the service's requests are the library's dataclasses,
partial options merge over the library's defaults, replies round-trip, the OpenAPI document is typed."""

import dataclasses
import json
import math
import pickle

import numpy as np
import pytest
from armopt_server.models import PlanRequest
from fastapi.testclient import TestClient

import armopt
from armopt import schema
from armopt.assets import scene_path
from armopt.sco import SQPParameters


def test_plan_request_pickles_with_nested_options():
    body = json.loads(scene_path("table").read_text())
    body.update(robot="iiwa14", options={"n_waypoints": 12, "sqp": {"max_iterations": 7, "qp_solver": "osqp"}})
    req = pickle.loads(pickle.dumps(PlanRequest.model_validate(body)))  # as sent to a solver process
    assert isinstance(req.options, armopt.PlanOptions) and isinstance(req.options.sqp, SQPParameters)
    assert req.options.n_waypoints == 12 and req.options.sqp.max_iterations == 7
    assert PlanRequest.model_validate({**body, "options": {}}).options == armopt.PlanOptions()


def test_partial_sqp_options_keep_the_library_defaults():
    """``{"sqp": {"qp_solver": "osqp"}}`` (not the default) changes the QP solver and nothing else: the planner's two
    measured stopping rules stay (TrajOpt's own defaults would be -inf for both)."""
    body = json.loads(scene_path("table").read_text())
    req = PlanRequest.model_validate({**body, "robot": "iiwa14", "options": {"sqp": {"qp_solver": "osqp"}}})
    default = armopt.PlanOptions()
    assert default.sqp.qp_solver != "osqp"  # else this would not test a change
    assert req.options.sqp.qp_solver == "osqp"
    assert req.options.sqp == dataclasses.replace(default.sqp, qp_solver="osqp")
    assert req.options.sqp.min_approx_improve_frac == 0.01 and req.options.sqp.min_violation_decrease == 0.01
    assert SQPParameters() == default.sqp  # in Python too: SQPParameters(qp_solver=...) keeps them
    assert SQPParameters.trajopt().min_approx_improve_frac == -math.inf == SQPParameters.trajopt().min_violation_decrease
    assert dataclasses.replace(req.options, sqp=default.sqp) == default
    # null is "the library default" too; a given value replaces exactly that field.
    opts = schema.load(schema.options(armopt.PlanOptions), {"sqp": {"min_violation_decrease": None, "max_iterations": 9}, "seed": 3})
    assert opts == dataclasses.replace(default, seed=3, sqp=dataclasses.replace(default.sqp, max_iterations=9))


def test_options_are_bounded_and_refuse_unknown_keys():
    O = schema.options(armopt.PlanOptions)
    with pytest.raises(armopt.InvalidInputError, match="n_waypoints"):
        schema.load(O, {"n_waypoints": 1})
    with pytest.raises(armopt.InvalidInputError, match="sqp.nope"):
        schema.load(O, {"sqp": {"nope": 1}})
    with pytest.raises(armopt.InvalidInputError, match="time_parameterization"):
        schema.load(O, {"time_parameterization": "fast"})


def test_plan_result_json_round_trip_with_non_finite_clearance():
    traj = armopt.TimedTrajectory([0.0, 0.5, 1.0], np.arange(16.0).reshape(2, 4, 2), ["a", "b"])
    attempt = armopt.planner.Attempt("straight", "converged", 4, armopt.PlanStatus.COLLISION, math.inf, 0.01)
    diag = armopt.planner.PlanDiagnostics([attempt], 4, 2, {"velocity": 1.5}, {}, 0.3, math.nan, "spline", {"total": 0.02})
    r = armopt.PlanResult(True, armopt.PlanStatus.SUCCESS, "ok", np.eye(2), traj, ["a", "b"], diag)
    text = schema.dump_json(r)
    data = json.loads(text)  # standard JSON: no NaN / Infinity tokens
    assert data["duration"] == 1.0 and data["status"] == "success"
    assert data["waypoints"] == [[1.0, 0.0], [0.0, 1.0]] and data["diagnostics"]["min_clearance"] is None
    assert data["diagnostics"]["attempts"][0]["min_clearance"] is None
    back = schema.load(armopt.PlanResult, text)
    np.testing.assert_array_equal(back.waypoints, r.waypoints)
    np.testing.assert_array_equal(back.trajectory.coefficients, traj.coefficients)
    assert back.trajectory.joint_names == ["a", "b"] and back.status is armopt.PlanStatus.SUCCESS
    assert back.diagnostics.attempts[0].min_clearance == math.inf and back.diagnostics.min_clearance == math.inf
    with pytest.raises(armopt.InvalidInputError, match="coefficients"):
        schema.load(armopt.PlanResult, {**data, "trajectory": {"breaks": [0, 1], "coefficients": [[1, 2]]}})


def test_goals_validate_once_and_keep_per_axis_tolerances():
    g = schema.load(armopt.PoseGoal, {"position": [0.5, 0, 0.4], "orientation_tolerance": [0.05, 0.05, None]})
    assert g.frame is None and g.orientation_tolerance == (0.05, 0.05, math.inf)
    assert schema.dump(g)["orientation_tolerance"] == [0.05, 0.05, None]
    with pytest.raises(armopt.InvalidInputError, match="position"):
        schema.load(armopt.PoseGoal, {"position": [0.5, 0]})
    from armopt.problem import GoalSpec

    with pytest.raises(armopt.InvalidInputError, match="goal needs"):
        schema.load(GoalSpec, {"tolerance": 0.01})


def test_openapi_bodies_are_the_library_types(tmp_path):
    from armopt_server import create_app

    doc = create_app(tmp_path).openapi()
    json.dumps(doc, allow_nan=False)  # valid JSON: no inf defaults
    defs = doc["components"]["schemas"]

    def body(path, method="post", code="200", part="responses"):
        op = doc["paths"][path][method]
        content = op["requestBody"]["content"] if part == "request" else op["responses"][code]["content"]
        return content["application/json"]["schema"]

    def resolve(s):
        return defs[s["$ref"].split("/")[-1]] if "$ref" in s else s

    for path, method in [(p, m) for p, ops in doc["paths"].items() for m in ops]:
        for code, reply in doc["paths"][path][method]["responses"].items():
            assert "application/json" in reply.get("content", {}), f"{method} {path} {code} has no typed reply"
    request = resolve(body("/v1/plan", part="request"))
    options = resolve(request["properties"]["options"])
    sqp = resolve(options["properties"]["sqp"])
    assert options["properties"]["n_waypoints"]["maximum"] == schema.MAX_PLAN_WAYPOINTS
    assert sqp["properties"]["min_approx_improve_frac"].get("default") == 0.01  # the library's default, shown as it is
    assert {"type": "null"} in sqp["properties"]["min_approx_improve_frac"]["anyOf"]  # null: the library default
    goal = resolve(request["properties"]["goal"])
    assert {"joints", "pose", "poses", "tolerance"} <= set(goal["properties"])
    reply = resolve(body("/v1/plan"))
    assert {"id", "success", "status", "waypoints", "trajectory", "duration", "diagnostics"} <= set(reply["properties"])
    diagnostics = resolve(reply["properties"]["diagnostics"])
    attempt = resolve(diagnostics["properties"]["attempts"]["items"])
    assert {"anyOf": [{"type": "number"}, {"type": "null"}]}.items() <= attempt["properties"]["min_clearance"].items()
    status = resolve(reply["properties"]["status"])
    assert set(status["enum"]) == {s.value for s in armopt.PlanStatus}
    ik = resolve(body("/v1/ik"))
    assert {"q", "solutions", "status", "joint_names", "frame"} <= set(ik["properties"])


def test_service_merges_partial_options_over_the_library_defaults(tmp_path, monkeypatch):
    """Over HTTP (the real app, a real solver process): exactly ``{"sqp": {"qp_solver": "osqp"}}``
    (not the default) reaches ``armopt.plan`` as PlanOptions() with only the QP solver changed; the
    stored request says so."""
    from armopt_server import create_app

    body = {
        "robot": "iiwa14",
        "start": [-0.7, 0.6, 0.0, -1.5, 0.0, 1.0, 0.0],
        "goal": {"joints": [0.7, 0.6, 0.0, -1.5, 0.0, 1.0, 0.0]},
        "options": {"sqp": {"qp_solver": "osqp"}},
    }
    with TestClient(create_app(tmp_path, workers=1)) as http:
        r = http.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text
        assert r.json()["success"], r.json()["message"]
        stored = http.get(f"/v1/plans/{r.json()['id']}").json()
    sent = schema.load(schema.options(armopt.PlanOptions), stored["request"]["options"])
    default = armopt.PlanOptions()
    assert default.sqp.qp_solver != "osqp"
    assert sent == dataclasses.replace(default, sqp=dataclasses.replace(default.sqp, qp_solver="osqp"))
    assert stored["request"]["options"]["sqp"]["min_approx_improve_frac"] == 0.01
    assert stored["request"]["options"]["sqp"]["min_violation_decrease"] == 0.01

"""The service's request models mirror the library's dataclasses and cross process boundaries."""

import json
import pickle

from armopt_server.models import PlanRequest, to_dataclass

import armopt
from armopt.assets import scene_path
from armopt.sco import SQPParameters


def test_plan_request_pickles_with_nested_option_models():
    body = json.loads(scene_path("table").read_text())
    body.update(robot="iiwa14", options={"n_waypoints": 12, "sqp": {"max_iterations": 7, "qp_solver": "osqp"}})
    req = pickle.loads(pickle.dumps(PlanRequest.model_validate(body)))  # as sent to a solver process
    opts = to_dataclass(armopt.PlanOptions, req.options)
    assert opts.n_waypoints == 12 and isinstance(opts.sqp, SQPParameters) and opts.sqp.max_iterations == 7
    # Defaults the JSON cannot carry (-inf) come back as the library's own.
    assert to_dataclass(armopt.PlanOptions, PlanRequest.model_validate({**body, "options": {}}).options) == armopt.PlanOptions()

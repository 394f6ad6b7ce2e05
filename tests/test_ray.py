"""The Ray backend on a real local cluster (``ray.init(num_cpus=2)``): batch planning, a worker
killed with SIGKILL mid-batch, and the service dispatching to actors (``armopt serve --ray``)."""

from __future__ import annotations

import json
import os
import signal
import tempfile
import time
from pathlib import Path

import httpx
import pytest

import armopt
from armopt.batch import plan_many, plan_one
from armopt.client import Client
from tests.conftest import DEV_PROBLEMS, PANDA_DIR, need_bench
from tests.test_batch import _bytes
from tests.test_service import running_server

ray = pytest.importorskip("ray", reason="Ray is in the test extra: pip install -e '.[test]'")


@pytest.fixture(scope="module")
def cluster():
    """A local 2-CPU cluster started by this process (and so stopped by it); yields its address."""
    if ray.is_initialized():
        ray.shutdown()
    ctx = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ctx.address_info["gcs_address"]
    ray.shutdown()


def test_batch_on_ray_survives_a_killed_worker_and_gives_every_problem_once_and_identical(cluster):
    need_bench()
    files = [str(f) for f in sorted(DEV_PROBLEMS.glob("*/*.json"))[::5]]
    reference = {str(Path(f).resolve()): _bytes(plan_one(f)) for f in files}
    results, killed = [], None
    for r in plan_many(files, workers=2, backend="ray"):
        results.append(r)
        if killed is None:  # kill -9 the actor that answered first; it holds the next problem already
            killed = r.record["worker"]["pid"]
            os.kill(killed, signal.SIGKILL)
    assert sorted(r.problem for r in results) == sorted(reference)  # every problem, each once
    for r in results:
        assert r.success, r.record["message"]
        assert _bytes(r.record) == reference[r.problem], r.problem
    retried = [r for r in results if r.record["attempts"] > 1]
    assert retried and all(r.record["worker"]["pid"] != killed for r in retried)
    assert ray.is_initialized()  # plan_many left the cluster it did not start running


def test_service_on_ray_plans_with_a_robot_registered_over_http(cluster, tmp_path):
    need_bench()
    problem = (DEV_PROBLEMS / "box/0004.json").read_text()
    rid = f"panda_ray_{os.getpid()}_{time.time_ns() % 10**9}"  # new each run: its files on the actors' side are new too
    with running_server(tmp_path / "data", workers=2, extra=("--ray", cluster)) as (base, _):
        assert httpx.get(base + "/v1/health").json()["workers"] == 2
        with Client(base) as client:
            client.register_robot(rid, PANDA_DIR / "panda.urdf", PANDA_DIR / "panda.srdf", PANDA_DIR)
            result = client.plan_problem(json.loads(problem), rid)
            assert result.success, result.message
            again = client.get_plan(result.id)
        r = httpx.post(base + "/v1/check", json={"robot": rid, "q": json.loads(problem)["start"], "obstacles": []})
        assert r.status_code == 200 and r.json()["in_collision"] is False
        r = httpx.post(base + "/v1/plan", json={**json.loads(problem), "robot": "nope"})
        assert r.status_code == 404
    # The actors got the robot's files from the object store (written on their node), not the API's paths.
    shipped = list((Path(tempfile.gettempdir()) / "armopt-ray-robots").glob(f"{rid}-*/robot.urdf"))
    assert shipped, "the registered robot's files never reached an actor"
    local = plan_one(str(DEV_PROBLEMS / "box/0004.json"))
    assert _bytes({"waypoints": again.waypoints.tolist(), "trajectory": armopt.schema.dump(again.trajectory)}) == _bytes(local)


def test_cli_batch_on_ray(cluster, tmp_path, capsys):
    need_bench()
    from armopt.cli import main

    files = [str(f) for f in sorted(DEV_PROBLEMS.glob("*/*.json"))[3:6]]
    out = tmp_path / "results.jsonl"
    assert main(["batch", *files, "--out", str(out), "--ray", cluster]) == 0  # joins the running cluster
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(r["problem"] for r in lines) == sorted(str(Path(f).resolve()) for f in files)
    assert all(r["success"] and r["attempts"] == 1 for r in lines)
    err = capsys.readouterr().err
    assert "3/3 in" in err and "on all Ray actors" in err and "3 succeeded, 0 failed" in err

"""Registration over HTTP answers at once; the collision geometry is built in the background.

Each test runs a real server with an empty geometry cache (``ARMOPT_CACHE_DIR`` in a temporary
folder), so the build really happens.
"""

import base64
import logging
import time
from pathlib import Path

import httpx
import pytest
import trimesh

from armopt.client import BadRequestError, Client
from tests.test_service import running_server

ARM = """<?xml version="1.0"?>
<robot name="mesh_arm">
  <link name="base"><collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
  <link name="upper">
    <visual><geometry><mesh filename="meshes/upper.stl"/></geometry></visual>
    <collision><origin xyz="0.15 0 0"/><geometry><mesh filename="meshes/upper.stl"/></geometry></collision>
  </link>
  <link name="fore">
    <collision><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.05 0.05"/></geometry></collision>
  </link>
  <link name="tool"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="2" effort="1"/></joint>
  <joint name="flange" type="fixed"><parent link="fore"/><child link="tool"/><origin xyz="0.3 0 0"/></joint>
</robot>
"""


def _stl() -> bytes:
    return trimesh.creation.box(extents=[0.3, 0.06, 0.06]).export(file_type="stl")


def _body(robot_id: str, mesh: bytes) -> dict:
    return {"id": robot_id, "urdf": ARM, "files": {"meshes/upper.stl": base64.b64encode(mesh).decode()}}


@pytest.fixture(scope="module")
def cold_server(tmp_path_factory):
    root = tmp_path_factory.mktemp("registry")
    mp = pytest.MonkeyPatch()
    mp.setenv("ARMOPT_CACHE_DIR", str(root / "cache"))  # the server inherits it: nothing is cached
    try:
        with running_server(root / "data", workers=1) as (base, _):
            yield base, root / "cache"
    finally:
        mp.undo()


def test_registration_answers_before_the_geometry_is_built_and_plans_wait_for_it(cold_server):
    base, cache = cold_server
    t0 = time.monotonic()
    r = httpx.post(base + "/v1/robots", json=_body("cold_arm", _stl()), timeout=60)
    assert r.status_code == 201, r.text
    info = r.json()
    # The reply comes from the checks alone, before the build's process has imported armopt.
    assert info["geometry"] == "building" and info["joint_names"] == ["shoulder", "elbow"] and info["tip_link"] == "tool"
    # The service answers meanwhile, and says what is going on.
    assert httpx.get(base + "/v1/health", timeout=10).status_code == 200
    state = httpx.get(base + "/v1/robots/cold_arm", timeout=10).json()
    assert state["geometry"] in ("building", "ready"), state
    # A plan whose time limit ends before the build is told the robot is building (409); the
    # build runs in a spawned process that imports armopt first, seconds against this 0.1 s.
    quick = {"robot": "cold_arm", "start": [0.0, 0.0], "goal": {"joints": [1.0, 0.5]}, "obstacles": [], "options": {"time_limit": 0.1}}
    r = httpx.post(base + "/v1/plan", json=quick, timeout=30)
    assert r.status_code == 409 and "still building its collision geometry" in r.json()["detail"], r.text
    # Time parameterization waits for the build within its route's time limit.
    r = httpx.post(base + "/v1/timing", json={"waypoints": [[0, 0], [0.5, 0.5]], "robot": "cold_arm"}, timeout=60)
    assert r.status_code == 200 and r.json()["duration"] > 0, r.text
    # A plan waits for the build (within its time limit) and then plans with the built geometry.
    plan = httpx.post(
        base + "/v1/plan",
        json={"robot": "cold_arm", "start": [0.0, 0.0], "goal": {"joints": [1.0, 0.5]}, "obstacles": [], "options": {"time_limit": 120}},
        timeout=200,
    )
    assert plan.status_code == 200, plan.text
    assert plan.json()["success"], plan.json().get("message")
    ready = httpx.get(base + "/v1/robots/cold_arm", timeout=10).json()
    assert ready["geometry"] == "ready" and 0 < ready["geometry_seconds"] < time.monotonic() - t0
    assert list(cache.rglob("*.bin")), "the build filled the (empty) geometry cache"


def test_a_failed_build_is_reported_and_frees_the_id(cold_server):
    base, _ = cold_server
    # The mesh file is there (the checks pass) but is not a mesh: the build fails.
    r = httpx.post(base + "/v1/robots", json=_body("broken_arm", b"solid nothing\nthis is not an stl\n"), timeout=60)
    assert r.status_code == 201, r.text
    deadline = time.monotonic() + 120
    while (info := httpx.get(base + "/v1/robots/broken_arm", timeout=10).json())["geometry"] == "building":
        assert time.monotonic() < deadline, "the build never finished"
        time.sleep(0.2)
    assert info["geometry"] == "failed" and "upper.stl" in info["geometry_error"], info
    assert "staging" not in info["geometry_error"]  # no server-internal path
    plan = httpx.post(base + "/v1/plan", json={"robot": "broken_arm", "start": [0, 0], "goal": {"joints": [1, 0]}}, timeout=30)
    assert plan.status_code == 422 and "building its collision geometry failed" in plan.json()["detail"], plan.text
    assert "correct the robot and register it again" in plan.json()["detail"]
    # The id is free again: the corrected robot registers.
    r = httpx.post(base + "/v1/robots", json=_body("broken_arm", _stl()), timeout=60)
    assert r.status_code == 201, r.text


def test_client_waits_for_the_build_with_a_progress_log(cold_server, caplog):
    base, _ = cold_server
    arm = trimesh.creation.box(extents=[0.31, 0.06, 0.06]).export(file_type="stl")  # not cached yet either
    with Client(base, timeout=30) as client, caplog.at_level(logging.INFO, logger="armopt.client"):
        r = client._request("POST", "/v1/robots", json=_body("waited_arm", arm))
        assert r["geometry"] == "building"
        info = client.wait_for_robot("waited_arm", timeout=120)
        assert info["geometry"] == "ready"
        assert "building collision geometry" in caplog.text and "collision geometry ready" in caplog.text
        with pytest.raises(BadRequestError, match="exists already"):
            client._request("POST", "/v1/robots", json=_body("waited_arm", arm))
        r = client.plan("waited_arm", [0.0, 0.0], {"joints": [0.5, -0.5]})
        assert r.success


def test_cli_registers_and_waits(cold_server, tmp_path):
    import subprocess
    import sys

    base, _ = cold_server
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "upper.stl").write_bytes(trimesh.creation.box(extents=[0.29, 0.06, 0.06]).export(file_type="stl"))
    (tmp_path / "arm.urdf").write_text(ARM)
    out = subprocess.run(
        [sys.executable, "-m", "armopt.cli", "register", "cli_arm", str(tmp_path / "arm.urdf"), "--server", base, "--timeout", "120"],
        capture_output=True,
        text=True,
        timeout=200,
    )
    assert out.returncode == 0, out.stderr
    assert "geometry ready" in out.stdout and "['shoulder', 'elbow']" in out.stdout
    assert "collision geometry ready" in out.stderr  # the progress log


def test_staging_folders_of_a_stopped_service_are_removed_at_start(tmp_path):
    """A service stopped during a build leaves its staging folder; the next start removes it (also
    one with the new service's own process id: a restarted container's service has the same id),
    and leaves those of a live process on this host and a recent one of another host."""
    import os
    import socket
    import subprocess
    import sys

    from armopt_server.registry import RobotRegistry

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    host = socket.gethostname()
    robots = tmp_path / "robots"
    left = robots / f".staging-{gone.stdout.strip()}@{host}@abc"
    same_id = robots / f".staging-{os.getpid()}@{host}@ghi"
    live = robots / f".staging-{os.getppid()}@{host}@def"
    other_host = robots / f".staging-{os.getppid()}@not-{host}@jkl"
    for folder in (left, same_id, live, other_host):
        (folder / "meshes").mkdir(parents=True)
        (folder / "robot.urdf").write_text(ARM)
    registry = RobotRegistry(tmp_path)
    assert not left.exists() and not same_id.exists()
    assert live.exists() and other_host.exists()
    registry.close()


def test_one_build_process_serves_every_registration(tmp_path, monkeypatch):
    """Builds run in one process kept between them (no spawn and import per robot); a build that
    fails leaves it serving the next."""
    import os

    from armopt_server.registry import RobotBuildFailed, RobotBuilding, RobotRegistry

    monkeypatch.setenv("ARMOPT_CACHE_DIR", str(tmp_path / "cache"))  # a real build: nothing cached
    registry = RobotRegistry(tmp_path)

    def children() -> set[str]:  # this process's children (of any of its threads), but multiprocessing's resource tracker
        pids = {p for task in Path(f"/proc/{os.getpid()}/task").iterdir() for p in (task / "children").read_text().split()}
        return {p for p in pids if b"resource_tracker" not in Path(f"/proc/{p}/cmdline").read_bytes()}

    def built(robot_id: str, mesh: bytes):
        body = _body(robot_id, mesh)
        registry.register(robot_id, body["urdf"], None, body["files"])
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                return registry.get(robot_id)
            except RobotBuilding:
                time.sleep(0.1)
        raise AssertionError(f"{robot_id} still building after 120 s")

    before = children()
    assert built("first", _stl()).id == "first"
    builder = children() - before
    assert len(builder) == 1
    with pytest.raises(RobotBuildFailed):
        built("broken", b"solid nothing\nendsolid nothing\n")  # an STL without a triangle
    assert built("second", _stl()).id == "second"
    assert children() - before == builder
    # A build past its time limit is ended with its process, fails with the reason, and the
    # next build gets a new process.
    from armopt_server import limits

    with monkeypatch.context() as m:
        m.setattr(limits, "GEOMETRY_BUILD_TIME_LIMIT", 0.0)
        with pytest.raises(RobotBuildFailed, match="took longer than 0 s, the limit; give simpler collision meshes"):
            built("slow", trimesh.creation.icosphere(subdivisions=3).export(file_type="stl"))
    assert not children() - before
    assert built("third", trimesh.creation.icosphere(subdivisions=3).export(file_type="stl")).id == "third"
    assert len(children() - before) == 1 and children() - before != builder
    registry.close()  # the service's stop: the build process ends
    assert not children() - before

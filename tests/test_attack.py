"""The service under attack and fault (issue 16), against the real server on loopback: inputs that
once got a bare 500 or wedged the solver pool, a token on both ports, concurrent registrations,
Schemathesis over the OpenAPI document, and kill -9 of solver processes and of the whole service
in the middle of a burst of plans."""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from armopt_server import limits

import armopt
from armopt.assets import scene_path
from tests.test_service import _children, running_server

REPO = Path(__file__).resolve().parent.parent
IIWA_START = [-0.7, 0.6, 0.0, -1.5, 0.0, 1.0, 0.0]
IIWA_GOAL = [0.7, 0.6, 0.0, -1.5, 0.0, 1.0, 0.0]


def _plan_body(**options) -> dict:
    return {"robot": "iiwa14", "start": IIWA_START, "goal": {"joints": IIWA_GOAL}, "options": {"n_waypoints": 10, **options}}


def _nested(depth: int):
    v: list = []
    for _ in range(depth - 1):
        v = [v]
    return v


def _urdf_chain(n_links: int, axis: str = "0 0 1") -> str:
    links = "".join(f'<link name="l{i}"/>' for i in range(n_links))
    joints = "".join(
        f'<joint name="j{i}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/><axis xyz="{axis}"/>'
        f'<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>'
        for i in range(n_links - 1)
    )
    return f'<robot name="chain">{links}{joints}</robot>'


def test_every_option_field_has_explicit_bounds():
    """Every number of PlanOptions, SQPParameters, IKOptions and Payload is bounded where it crosses
    the boundary (its annotation in the library: armopt.schema builds the request schema from it)."""
    from armopt import schema
    from armopt.ik import IKOptions

    doc = schema.adapter(schema.options(armopt.PlanOptions)).json_schema()
    defs = {**doc.pop("$defs"), "PlanOptions": doc}
    defs["IKOptions"] = schema.adapter(IKOptions).json_schema()

    def numbers(s):
        if s.get("type") in ("number", "integer"):
            yield s
        for key in ("anyOf", "prefixItems"):
            for x in s.get(key, ()):
                yield from numbers(x)
        for key in ("items", "additionalProperties"):
            if isinstance(s.get(key), dict):
                yield from numbers(s[key])

    for cls in ("PlanOptions", "SQPParameters", "IKOptions", "Payload"):
        for name, prop in defs[cls]["properties"].items():
            for n in numbers(prop):
                assert {"minimum", "exclusiveMinimum"} & set(n) and {"maximum", "exclusiveMaximum"} & set(n), (
                    f"{cls}.{name} is unbounded: {prop}"
                )


def test_json_depth_is_measured_without_recursion():
    assert not limits.json_depth_exceeds({"a": [[1, 2], {"b": [3]}]}, 4)
    assert limits.json_depth_exceeds({"a": [[1, 2], {"b": [3]}]}, 3)
    assert limits.json_depth_exceeds(_nested(100_000), 16)  # far past Python's recursion limit


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = tmp_path_factory.mktemp("attack") / "data"
    with running_server(data, workers=1) as (base, _):
        yield base


#: Each input that once got a bare 500 (or, nested, wedged the pool; time_limit -31 cost a solver
#: process), or was silently taken as another value (true or "0.1" for a coordinate): (name,
#: method, path, JSON body or raw bytes, expected status, text of the detail).
BAD_INPUTS = [
    ("offset 2**63", "GET", f"/v1/plans?offset={2**63}", None, 422, "offset"),
    ("ragged waypoint rows", "POST", "/v1/timing", {"waypoints": [[0, 0], [1]], "vmax": 1, "amax": 1}, 422, "same length"),
    ("vmax 1e-300", "POST", "/v1/timing", {"waypoints": [[0, 0], [1, 1]], "vmax": 1e-300, "amax": 1}, 422, "greater than or equal to 0.000001"),
    ("n_waypoints 2**64", "POST", "/v1/plan", _plan_body(n_waypoints=2**64), 422, "n_waypoints"),
    ("seed -1", "POST", "/v1/plan", _plan_body(seed=-1), 422, "options.seed"),
    ("max_attempts 0", "POST", "/v1/ik", {"robot": "iiwa14", "target": {"position": [0.5, 0, 0.5]}, "options": {"max_attempts": 0}}, 422, "max_attempts"),
    ("IK target at 1e221", "POST", "/v1/ik", {"robot": "iiwa14", "target": {"position": [1e221, 0, 0]}}, 422, "less than or equal to 10000"),
    ("NUL in a file name", "POST", "/v1/robots", {"id": "nul", "urdf": _urdf_chain(2), "files": {"a\x00b.stl": ""}}, 422, "files"),
    ("3,000-link chain", "POST", "/v1/robots", {"id": "chain3000", "urdf": _urdf_chain(3000)}, 422, f"at most {limits.MAX_LINKS}"),
    ("joint axis 0 0 0", "POST", "/v1/robots", {"id": "zeroaxis", "urdf": _urdf_chain(2, "0 0 0")}, 422, "zero axis"),
    ("nested 300 deep", "POST", "/v1/plan", {**_plan_body(), "source": _nested(300)}, 422, "deeper than 16"),
    ("nested 600 deep", "POST", "/v1/plan", {**_plan_body(), "source": _nested(600)}, 422, "deeper than 16"),
    ("nested 100,000 deep", "POST", "/v1/plan", b"[" * 100_000 + b"]" * 100_000, 422, "deeper than 16"),
    ("time_limit -31", "POST", "/v1/plan", _plan_body(time_limit=-31), 422, "options.time_limit: Input should be greater than or equal to 0.1"),
    ("sample period 1e-5", "POST", "/v1/timing", {"waypoints": [IIWA_START, IIWA_GOAL], "robot": "iiwa14", "sample_period": 1e-5}, 422, "at most 20000"),
    ("unknown robot id with a leading dot", "POST", "/v1/plan", {**_plan_body(), "robot": ".x.tmp"}, 422, "robot"),
    ("a body that is not UTF-8", "POST", "/v1/check", b"\xff\xfe{", 400, "UTF-8"),
    ("a joint value true", "POST", "/v1/plan", {**_plan_body(), "start": [True] + IIWA_START[1:]}, 422, "start.0: Input should be a valid number"),
    ("a joint value as a string", "POST", "/v1/check", {"robot": "iiwa14", "q": ["0.1"] + IIWA_START[1:]}, 422, "Input should be a valid number"),
    ("a box side as a string", "POST", "/v1/plan", {**_plan_body(), "obstacles": [{"type": "box", "name": "b", "size": ["0.1", 0.1, 0.1], "position": [2, 0, 0]}]}, 422, "Input should be a valid number"),
]  # fmt: skip


@pytest.mark.parametrize("name,method,path,body,status,message", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_each_once_fatal_input_gets_a_4xx_saying_what_was_wrong(server, name, method, path, body, status, message):
    kwargs = {"content": body, "headers": {"content-type": "application/json"}} if isinstance(body, bytes) else {"json": body}
    t0 = time.monotonic()
    r = httpx.request(method, server + path, timeout=60, **kwargs)
    assert r.status_code == status, (r.status_code, r.text[:500])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and message in detail, detail
    assert time.monotonic() - t0 < 20  # refused, not solved
    health = httpx.get(server + "/v1/health").json()
    assert health["status"] == "ok" and health["alive"] == health["workers"] == 1


def test_a_210_mb_chunked_body_gets_a_413_before_it_is_read(server):
    host, port = server.split("//")[1].split(":")
    chunk = b"x" * (1 << 20)
    sent = 0
    with socket.create_connection((host, int(port))) as s:
        s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
        try:
            for _ in range(210):
                s.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
                sent += len(chunk)
            s.sendall(b"0\r\n\r\n")
        except OSError:  # the server closed the connection once past the limit
            pass
        s.settimeout(30)
        reply = s.recv(4096).decode(errors="replace")
    assert " 413 " in reply.splitlines()[0], reply[:300]
    assert f"limit of {limits.MAX_BODY} bytes" in reply
    assert httpx.get(server + "/v1/health").json()["status"] == "ok"


def test_the_wedge_sequence_leaves_the_service_answering(server):
    """Requests that fail before, inside and after the solver process, many times over on the one
    solver process: every one gets its 4xx and a plan still goes through, on the same process."""
    pid = httpx.get(server + "/v1/health").json()
    for _ in range(3):
        for body in ({**_plan_body(), "source": _nested(600)}, _plan_body(time_limit=-31), _plan_body(n_waypoints=2**64)):
            assert httpx.post(server + "/v1/plan", json=body, timeout=60).status_code == 422
    r = httpx.post(server + "/v1/plan", json=_plan_body(), timeout=120)
    assert r.status_code == 200 and r.json()["success"], r.text[:300]
    assert httpx.get(server + f"/v1/plans/{r.json()['id']}").status_code == 200
    health = httpx.get(server + "/v1/health").json()
    assert health["alive"] == 1 and health["replaced"] == pid["replaced"]  # no process was lost or replaced


def test_robot_ids_and_concurrent_registrations_of_one_id(server):
    urdf = _urdf_chain(3)
    r = httpx.post(server + "/v1/robots", json={"id": ".x.tmp", "urdf": urdf})
    assert r.status_code == 422 and "id" in r.json()["detail"]
    with ThreadPoolExecutor(6) as ex:
        codes = list(
            ex.map(lambda _: httpx.post(server + "/v1/robots", json={"id": "twin", "urdf": urdf}, timeout=60).status_code, range(6))
        )
    assert sorted(codes) == [201] + [409] * 5, codes
    assert httpx.post(server + "/v1/robots", json={"id": "x", "urdf": urdf}, timeout=60).status_code == 201
    ids = [x["id"] for x in httpx.get(server + "/v1/robots", timeout=60).json()]
    assert {"twin", "x", "iiwa14"} <= set(ids) and not [i for i in ids if i.startswith(".")]
    r = httpx.post(server + "/v1/timing", json={"waypoints": [[0, 0], [0.5, 0.5]], "robot": "twin"}, timeout=60)
    assert r.status_code == 200 and r.json()["duration"] > 0


def test_the_openapi_document_declares_every_error_reply(server):
    doc = httpx.get(server + "/openapi.json").json()
    assert "HTTPValidationError" not in doc["components"]["schemas"]
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            codes = set(op["responses"])
            want = {"400", "413"} if path == "/v1/health" else {"400", "401", "404", "413", "422", "503", "504"}
            assert want <= codes, (method, path, codes)
            for code in codes - {"200", "201"}:
                assert op["responses"][code]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/ErrorReply"}


def test_with_a_token_no_route_on_either_port_answers_without_it(tmp_path):
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    token = "s3cret-Tok"
    with running_server(tmp_path / "data", token=token, viewer=True) as (base, viewer_port):
        doc = httpx.get(base + "/openapi.json", headers={"Authorization": f"Bearer {token}"}).json()
        for path, ops in doc["paths"].items():
            for method in ops:
                url = base + path.replace("{plan_id}", "abc")
                for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": token}):
                    r = httpx.request(method, url, json={}, headers=headers)
                    if path == "/v1/health":
                        assert r.status_code == 200
                    else:
                        assert r.status_code == 401 and "Bearer" in r.json()["detail"], (method, path, r.status_code)
        for path in ("/docs", "/openapi.json", "/nowhere"):
            assert httpx.get(base + path).status_code == 401
        assert httpx.get(base + "/v1/robots", headers={"Authorization": f"Bearer {token}"}).status_code == 200
        # The viewer port: the page, its files and the websocket need the token as well.
        viewer = f"http://127.0.0.1:{viewer_port}"
        for path in ("/", "/index.html", "/?token=wrong", "/assets/"):
            r = httpx.get(viewer + path)
            assert r.status_code == 401 and "token" in r.text, (path, r.status_code)
        subprotocol = f"viser-v{viser.__version__}"
        with pytest.raises(InvalidStatus, match="401"):
            connect(f"ws://127.0.0.1:{viewer_port}/", subprotocols=[subprotocol], open_timeout=10)
        r = httpx.get(viewer + f"/?token={token}")
        assert r.status_code == 200 and "<html" in r.text.lower()
        cookie = r.headers["set-cookie"]
        assert "HttpOnly" in cookie and token not in cookie
        name_value = cookie.split(";")[0]
        assert httpx.get(viewer + "/index.html", headers={"Cookie": name_value}).status_code == 200
        with connect(f"ws://127.0.0.1:{viewer_port}/", subprotocols=[subprotocol], additional_headers={"Cookie": name_value}) as ws:
            assert ws.recv(timeout=30)  # the scene streams once the token was shown
        with connect(
            f"ws://127.0.0.1:{viewer_port}/", subprotocols=[subprotocol], additional_headers={"Authorization": f"Bearer {token}"}
        ) as ws:
            assert ws.recv(timeout=30)


def test_schemathesis_finds_no_server_error_and_no_reply_off_the_schema(tmp_path):
    """Every Schemathesis check over every operation, a bounded run (~40 s here)."""
    st = shutil.which("schemathesis", path=str(Path(sys.executable).parent)) or shutil.which("schemathesis")
    if st is None:
        pytest.skip("schemathesis is not installed (pip install -e '.[test]')")
    with running_server(tmp_path / "data", viewer=True, workers=2) as (base, _):
        cmd = [
            st, "--config-file", str(REPO / "benchmarks" / "schemathesis.toml"), "run", base + "/openapi.json",
            "--checks", "all", "--max-response-time", "33", "--max-examples", "15", "--seed", "16", "--request-timeout", "60", "--workers", "2",
            "--report", "json", "--report-dir", str(tmp_path / "report"),
        ]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)  # (its cache goes there)
        report = json.loads(next((tmp_path / "report").glob("json-*.json")).read_text())
        assert out.returncode == 0 and report["failures"] == [] and report["errors"] == [], out.stdout[-5000:]
        assert report["operations"]["tested"] == report["operations"]["total"] == 12
        assert report["test_cases"]["generated"] >= 500
        health = httpx.get(base + "/v1/health").json()
        assert health["status"] == "ok"


def _start(data: Path, port: int) -> subprocess.Popen:
    args = [sys.executable, "-m", "armopt.cli", "serve", "--port", str(port), "--data-dir", str(data), "--workers", "2"]
    args += ["--no-viewer", "--no-demo", "--log-level", "warning"]
    env = {k: v for k, v in os.environ.items() if k != "ARMOPT_TOKEN"}
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 120
    while True:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        assert proc.poll() is None and time.monotonic() < deadline, "the service did not start"
        time.sleep(0.2)


def burst(base: str, n: int, answered: list, errors: list) -> list[threading.Thread]:
    """``n`` concurrent plans; the ids of those answered go to ``answered``, other outcomes to ``errors``."""

    def one(i: int) -> None:
        try:
            r = httpx.post(base + "/v1/plan", json=_plan_body(seed=i, n_waypoints=8), timeout=120)
        except httpx.HTTPError as exc:
            errors.append(type(exc).__name__)
            return
        if r.status_code == 200:
            answered.append(r.json()["id"])
        else:
            errors.append(r.status_code)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    return threads


def test_kill_9_of_solvers_and_of_the_service_mid_burst_loses_no_answered_plan(tmp_path):
    from tests.test_service import _free_ports

    data = tmp_path / "data"
    (port,) = _free_ports(1)
    base = f"http://127.0.0.1:{port}"
    proc = _start(data, port)
    answered: list[str] = []
    errors: list = []
    try:
        # 1. Solver processes killed mid-burst: those plans get 503 and the pool is whole again.
        threads = burst(base, 12, answered, errors)
        deadline = time.monotonic() + 30
        while httpx.get(base + "/v1/health").json()["busy"] < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        solvers = [pid for pid in _children(proc.pid) if "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text()]
        assert len(solvers) == 2, solvers  # (not the resource tracker)
        for pid in solvers:
            os.kill(pid, signal.SIGKILL)
        for t in threads:
            t.join()
        assert set(errors) <= {503}, errors
        deadline = time.monotonic() + 60
        while (h := httpx.get(base + "/v1/health").json())["alive"] < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert h["alive"] == 2 and h["replaced"] >= 2, h
        assert httpx.post(base + "/v1/plan", json=_plan_body(), timeout=120).status_code == 200
        # 2. The whole service killed mid-burst, then started again on the same data.
        errors.clear()
        threads = burst(base, 30, answered, errors)
        deadline = time.monotonic() + 60
        while len(answered) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.kill()
        proc.wait()
        for t in threads:
            t.join()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert len(answered) >= 3
    db = sqlite3.connect(data / "armopt.sqlite3")
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()
    proc = _start(data, port)
    try:
        for plan_id in answered:
            r = httpx.get(f"{base}/v1/plans/{plan_id}", timeout=30)
            assert r.status_code == 200 and r.json()["id"] == plan_id
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) in (0, 128 + 15, -15)


def test_sigterm_stops_the_service_during_long_solves(tmp_path):
    from tests.test_service import _free_ports

    (port,) = _free_ports(1)
    base = f"http://127.0.0.1:{port}"
    proc = _start(tmp_path / "data", port)
    children = _children(proc.pid)
    try:
        slow = _plan_body(n_waypoints=200, max_initializations=64, time_limit=120)
        slow["goal"]["joints"] = [0.7, -0.6, 0.0, 1.5, 0.0, -1.0, 0.0]
        slow["obstacles"] = json.loads(scene_path("table").read_text())["obstacles"]
        threads = burst_of(base, slow, 4)
        deadline, busy = time.monotonic() + 30, 0
        while busy < 2 and time.monotonic() < deadline:
            busy = httpx.get(base + "/v1/health").json()["busy"]
            time.sleep(0.05)
        assert busy == 2  # both solvers in a solve (and two more requests queued): stop now
        t0 = time.monotonic()
        proc.terminate()
        assert proc.wait(timeout=30) in (0, 128 + 15, -15)
        assert time.monotonic() - t0 < 20
        for t in threads:
            t.join()
        deadline = time.monotonic() + 5
        while any(Path(f"/proc/{c}").exists() for c in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [c for c in children if Path(f"/proc/{c}").exists()]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def burst_of(base: str, body: dict, n: int) -> list[threading.Thread]:
    def one() -> None:
        try:
            httpx.post(base + "/v1/plan", json=body, timeout=60)
        except httpx.HTTPError:
            pass

    threads = [threading.Thread(target=one) for _ in range(n)]
    for t in threads:
        t.start()
    return threads


def test_registered_file_names_stay_inside_the_robot_folder(server):
    for bad in ("../x.stl", "/abs.stl", "a\\b.stl", ".."):
        r = httpx.post(server + "/v1/robots", json={"id": "paths", "urdf": _urdf_chain(2), "files": {bad: base64.b64encode(b"x").decode()}})
        assert r.status_code == 422, (bad, r.text)

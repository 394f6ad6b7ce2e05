"""The real service over HTTP: uvicorn in a subprocess on free loopback ports, a real SQLite file."""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import pytest

import armopt
from armopt.assets import scene_path
from armopt.client import AuthenticationError, BadRequestError, Client, ConnectionFailed, NotFoundError
from tests.conftest import BENCH, DEV_PROBLEMS, PANDA_DIR, need_bench


def _free_ports(k: int) -> list[int]:
    """k distinct free loopback ports (all held open while choosing: a port closed and asked for
    again can come back, and the REST server and the viewer then collide)."""
    socks = [socket.socket() for _ in range(k)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@contextmanager
def running_server(
    data_dir: Path, *, token: str | None = None, viewer: bool = False, demo: bool = False, workers: int = 1, extra: tuple[str, ...] = ()
):
    port, viewer_port = _free_ports(2)
    args = [
        sys.executable,
        "-m",
        "armopt.cli",
        "serve",
        "--port",
        str(port),
        "--data-dir",
        str(data_dir),
        "--workers",
        str(workers),
        "--log-level",
        "warning",
    ]
    if viewer:
        args += ["--viewer-port", str(viewer_port)]
    else:
        viewer_port = None
        args += ["--no-viewer"]
    if not demo:
        args += ["--no-demo"]
    args += list(extra)
    env = {k: v for k, v in os.environ.items() if k != "ARMOPT_TOKEN"}
    if token:
        env["ARMOPT_TOKEN"] = token
    log = open(data_dir.parent / f"server-{port}.log", "w")
    proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited early:\n{Path(log.name).read_text()[-3000:]}")
            try:
                if httpx.get(base + "/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server did not come up:\n{Path(log.name).read_text()[-3000:]}")
            time.sleep(0.2)
        yield base, viewer_port
        # A clean stop: SIGTERM ends the service, its solver and viewer processes, with nothing in the log.
        children = _children(proc.pid)
        proc.terminate()
        assert proc.wait(timeout=20) in (0, 128 + 15, -15)
        deadline = time.monotonic() + 5
        while any(Path(f"/proc/{c}").exists() for c in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [c for c in children if Path(f"/proc/{c}").exists()], "processes left behind"
        text = Path(log.name).read_text()
        assert "Traceback" not in text and "leaked" not in text, text[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


def _children(pid: int) -> list[int]:
    """Child process ids (Linux; empty elsewhere)."""
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = tmp_path_factory.mktemp("svc") / "data"
    with running_server(data, workers=2) as (base, _):
        yield base, data


def _bench(name: str) -> dict:
    need_bench()
    return json.loads((DEV_PROBLEMS / name).read_text())


def test_plan_a_bench_problem_through_the_client_and_fetch_it_after_a_restart(tmp_path):
    need_bench()
    data = tmp_path / "data"
    problem = _bench("box/0004.json")
    with running_server(data) as (base, _):
        with Client(base) as client:
            info = client.register_robot("panda_mbm", PANDA_DIR / "panda.urdf", PANDA_DIR / "panda.srdf", PANDA_DIR)
            assert info["joint_names"] == problem["joint_names"]
            result = client.plan_problem(problem, "panda_mbm")
            assert result.success, result.message
            assert result.id and isinstance(result.trajectory, armopt.TimedTrajectory)
            # Stored before the reply was sent.
            assert client.get_plan(result.id).created == pytest.approx(result.created)
            listed = client.plans()
            assert listed["total"] == 1 and listed["items"][0]["id"] == result.id
    # Validate the returned motion here, independently of the server.
    p = armopt.load_problem(DEV_PROBLEMS / "box/0004.json")
    checker = armopt.CollisionChecker(p.robot, p.scene)
    assert checker.check_path(result.waypoints).collision_free
    assert checker.check_trajectory(result.trajectory).collision_free
    np.testing.assert_allclose(result.waypoints[[0, -1]], [p.start, p.goal_joints], atol=1e-3)
    assert (data / "armopt.sqlite3").is_file()
    with running_server(data) as (base, _):
        with Client(base) as client:
            again = client.get_plan(result.id)
            assert again.success and again.robot == "panda_mbm"
            np.testing.assert_allclose(again.waypoints, result.waypoints)
            assert again.trajectory.duration == pytest.approx(result.trajectory.duration)
            assert "panda_mbm" in [r["id"] for r in client.robots()]  # the registered robot persists


def test_ik_timing_and_check_round_trips(server):
    base, _ = server
    with Client(base) as client:
        robots = {r["id"]: r for r in client.robots()}
        assert {"iiwa14", "ur5e"} <= set(robots)
        iiwa = armopt.load_robot(*armopt.assets.robot_paths("iiwa14"))
        q = np.array(robots["iiwa14"]["named_states"]["side"])
        pos, quat = armopt.matrix_to_pose(iiwa.fk(q))
        res = client.ik("iiwa14", pos, quat)
        assert res.success and res.position_error <= 1e-4
        np.testing.assert_allclose(iiwa.fk(res.q)[:3, 3], pos, atol=1e-4)
        W = np.linspace(iiwa.named_states["ready"], q, 5)
        traj = client.time_parameterize(W, robot="iiwa14")
        assert traj.duration > 0 and traj.max_violation(iiwa.velocity_limits, iiwa.acceleration_limits) <= 1e-9
        np.testing.assert_allclose(traj.sample(traj.breaks[::3])[0], W, atol=1e-9)  # 3 pieces per segment
        one = client.time_parameterize(W, robot="iiwa14", subdivisions=1)
        np.testing.assert_allclose(one.sample(one.breaks)[0], W, atol=1e-9)
        # A waypoint on a joint limit: the robot's spline stops that joint there, within its limits;
        # the same path with bare rates (no robot, no position limits) passes it.
        Wl = np.array([iiwa.named_states["ready"], iiwa.named_states["ready"], q])
        Wl[1, 0] = iiwa.upper[0]
        Wl[0, 0] = iiwa.upper[0] - 0.8
        Wl[2, 0], Wl[2, 3] = iiwa.upper[0] - 0.1, -0.3  # the other joints' longer move at its end makes the spline swing past
        on = client.time_parameterize(Wl, robot="iiwa14")
        assert on.position_bounds()[1][0] <= iiwa.upper[0] + 1e-12
        jerky = client.time_parameterize(Wl, robot="iiwa14", method="jerk_limited")
        assert jerky.position_bounds()[1][0] <= iiwa.upper[0] + 1e-12
        bare = client.time_parameterize(Wl, vmax=iiwa.velocity_limits.tolist(), amax=iiwa.acceleration_limits.tolist())
        assert bare.position_bounds()[1][0] > iiwa.upper[0] + 0.05
        free = client.check("iiwa14", q=iiwa.named_states["ready"])
        assert free["in_collision"] is False and free["min_distance"] > 0
        box = [{"name": "block", "shape": "box", "size": [0.3, 0.3, 0.3], "position": iiwa.fk(q)[:3, 3].tolist()}]
        hit = client.check("iiwa14", q=q, obstacles=box)
        assert hit["in_collision"] is True and hit["contacts"][0]["other"] == "block"
        path = client.check("iiwa14", path=W, obstacles=box)
        assert path["collision_free"] is False and path["bodies"][1] == "block"


def test_pose_goal_plan_on_a_bundled_robot(server):
    base, _ = server
    problem = json.loads(scene_path("shelf").read_text())
    with Client(base) as client:
        result = client.plan_problem(problem, "iiwa14", goal_kind="pose")
        assert result.success, result.message
        assert client.get_plan(result.id).status == result.status


def test_health_answers_while_plans_run(server):
    base, _ = server
    slow = json.loads(scene_path("table").read_text())
    slow["robot"] = "iiwa14"
    slow["options"] = {"max_initializations": 8, "n_waypoints": 40}
    done, spans = [], []  # each plan request's (status, sent, answered)

    def post() -> None:
        t0 = time.perf_counter()
        status = httpx.post(base + "/v1/plan", json=slow, timeout=120).status_code
        done.append(status)
        spans.append((t0, time.perf_counter()))

    threads = [threading.Thread(target=post) for _ in range(3)]
    for t in threads:
        t.start()
    probes = []  # each health probe's (sent, answered)
    while any(t.is_alive() for t in threads):
        t0 = time.perf_counter()
        assert httpx.get(base + "/v1/health", timeout=5).status_code == 200
        probes.append((t0, time.perf_counter()))
        time.sleep(0.05)
    for t in threads:
        t.join()
    assert done == [200, 200, 200]
    # Answered while a plan request was in flight (3 requests on 2 solvers: one waits for another).
    assert any(a0 < p0 and p1 < a1 for p0, p1 in probes for a0, a1 in spans)
    assert max(p1 - p0 for p0, p1 in probes) < 2.0  # never queued behind a solve


def test_the_token_protects_every_route_but_health(tmp_path):
    with running_server(tmp_path / "data", token="s3cret") as (base, _):
        assert httpx.get(base + "/v1/health").status_code == 200
        for method, path in (("GET", "/v1/robots"), ("GET", "/v1/plans"), ("POST", "/v1/plan"), ("GET", "/docs"), ("GET", "/openapi.json")):
            r = httpx.request(method, base + path, json={})
            assert r.status_code == 401 and "Bearer" in r.json()["detail"]
        with pytest.raises(AuthenticationError, match="401"):
            Client(base).robots()
        with pytest.raises(AuthenticationError):
            Client(base, token="wrong").robots()
        assert Client(base, token="s3cret").robots()


def _post(base, path, body=None, content=None, headers=None):
    return httpx.post(base + path, json=body, content=content, headers=headers, timeout=60)


def test_every_kind_of_bad_input_gets_a_4xx_with_a_message(server):
    base, _ = server
    good = json.loads(scene_path("table").read_text())
    good["robot"] = "iiwa14"

    def variant(**changes):
        body = json.loads(json.dumps(good))
        for key, value in changes.items():
            body[key] = value
        return body

    cases = [
        ("malformed JSON", dict(content=b"{not json", headers={"content-type": "application/json"}), 422, "JSON"),
        ("unknown robot", dict(body=variant(robot="kuka_kr6")), 404, "iiwa14"),
        ("wrong joint count", dict(body=variant(start=[0.0] * 6, joint_names=None)), 422, "7 joint values"),
        (
            "NaN",
            dict(
                content=json.dumps(variant()).replace('"start": [', '"start": [NaN, ', 1).encode(),
                headers={"content-type": "application/json"},
            ),
            422,
            "finite",
        ),
        ("oversized array", dict(body=variant(start=[0.0] * 100, joint_names=None)), 422, "at most 64"),
        (
            "unknown frame",
            dict(body=variant(goal={"pose": {"frame": "nowhere", "position": [0.5, 0, 0.5]}})),
            422,
            "unknown frame 'nowhere'",
        ),
        ("bad obstacle", dict(body=variant(obstacles=[{"name": "x", "shape": "cone"}])), 422, "obstacles.0.shape"),
        ("bad option", dict(body=variant(options={"n_waypoints": 2})), 422, "n_waypoints"),
        ("unknown option", dict(body=variant(options={"warp_speed": True})), 422, "warp_speed"),
        ("unknown QP backend", dict(body=variant(options={"sqp": {"qp_solver": "nosuch"}})), 422, "qp_solver must be"),
        ("no goal", dict(body=variant(goal={})), 422, "goal needs"),
        (
            "bad quaternion",
            dict(
                body=variant(goal={"pose": {"position": [0.5, 0, 0.5], "quaternion_wxyz": [0, 0, 0, 0]}}),
            ),
            422,
            "unit quaternion",
        ),
    ]
    for name, kwargs, status, message in cases:
        r = _post(base, "/v1/plan", **kwargs)
        assert r.status_code == status, (name, r.status_code, r.text[:300])
        assert message in r.text, (name, r.text[:300])
    assert httpx.get(base + "/v1/plans/doesnotexist").status_code == 404
    assert httpx.get(base + "/v1/plans", params={"limit": 0}).status_code == 422
    r = _post(base, "/v1/ik", {"robot": "iiwa14", "target": {"position": [0.5, 0, 0.5], "frame": "nope"}})
    assert r.status_code == 422 and "unknown frame" in r.text
    r = _post(base, "/v1/timing", {"waypoints": [[0, 0], [1, 1]], "vmax": [1, 0], "amax": [1, 1]})
    assert r.status_code == 422 and r.json()["detail"] == "vmax.1: Input should be greater than or equal to 0.000001"
    r = _post(base, "/v1/timing", {"waypoints": [[0, 0], [1, 1]]})
    assert r.status_code == 422 and "give 'robot'" in r.text
    r = _post(base, "/v1/check", {"robot": "iiwa14", "q": [0.0] * 7, "path": [[0.0] * 7]})
    assert r.status_code == 422 and "exactly one" in r.text
    r = _post(base, "/v1/robots", {"id": "bad", "urdf": "<robot name='x'><link name='a'>"})
    assert r.status_code == 422 and "malformed URDF" in r.text
    r = _post(base, "/v1/robots", {"id": "../escape", "urdf": "<robot/>"})
    assert r.status_code == 422
    r = _post(base, "/v1/robots", {"id": "iiwa14", "urdf": "<robot/>"})
    assert r.status_code == 409 and "exists already" in r.text
    # A declared body larger than the limit is refused before it is read.
    with socket.create_connection(("127.0.0.1", int(base.rsplit(":", 1)[1]))) as s:
        s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 999999999999\r\n\r\n{}")
        reply = s.recv(4096).decode()
    assert " 413 " in reply.splitlines()[0]
    with pytest.raises(NotFoundError):
        Client(base).get_plan("nope")
    with pytest.raises(BadRequestError, match="7 joint values"):
        Client(base).plan("iiwa14", [0.0] * 3, armopt.JointGoal([0.0] * 7))
    # NaN is refused by the client itself (JSON has no NaN; sent as null, an optional field would take its default).
    with pytest.raises(armopt.InvalidInputError, match="NaN"):
        Client(base).plan("iiwa14", [0.0] * 7, armopt.JointGoal([0.0] * 7), options={"time_limit": float("nan")})
    # Connection reuse: the pooled connection serves many requests, from several threads at once.
    client = Client(base)
    with ThreadPoolExecutor(4) as ex:
        assert all(h["status"] == "ok" for h in ex.map(lambda _: client.health(), range(40)))


def test_the_client_says_when_no_server_answers():
    (port,) = _free_ports(1)
    with pytest.raises(ConnectionFailed, match=f"cannot reach http://127.0.0.1:{port}/v1/health"):
        Client(f"http://127.0.0.1:{port}", timeout=5).health()
    with pytest.raises(armopt.ArmoptError, match="base_url"):
        Client("no-scheme-here:abc")


def test_the_client_keeps_a_path_prefix_and_says_when_the_answer_is_late():
    """A server behind a proxy at /armopt, and one that answers too late (a stand-in HTTP server)."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    seen = []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self):
            seen.append(self.path)
            if self.path.endswith("/slow"):
                time.sleep(2.0)
            body = b'{"status": "ok"}'
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    with ThreadingHTTPServer(("127.0.0.1", 0), Handler) as httpd:
        threading.Thread(target=httpd.serve_forever, daemon=True).start()
        base = f"http://127.0.0.1:{httpd.server_address[1]}/armopt/"
        assert Client(base).health() == {"status": "ok"} and seen == ["/armopt/v1/health"]
        with pytest.raises(ConnectionFailed, match="no answer .* within 0.3 s"):
            Client(base, timeout=0.3)._request("GET", "/slow")
        httpd.shutdown()


def _need_chromium() -> str:
    """Debian's chromium, which .ci/run installs (tests install nothing themselves)."""
    path = shutil.which("chromium")
    if path is None:
        message = "the viewer test needs Debian's chromium: apt-get install -y chromium (.ci/run installs it)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return path


def _picture(png: bytes) -> dict:
    """What the viewer's screenshot shows below Viser's notices and left of its GUI panel: the share
    of drawn pixels, of the iiwa14's orange and of the obstacles' blue-grey (hues, not exact colours:
    the lighting fades in). The top rows hold the "software WebGL" notice, whose orange bar alone
    would pass for the robot."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    canvas = img[200:, : int(img.shape[1] * 0.7)]
    r, g, b = canvas[..., 0], canvas[..., 1], canvas[..., 2]
    return {
        "shape": img.shape,
        "drawn": (np.abs(canvas - 255).max(axis=2) > 40).mean(),  # the grid alone: ~0 %
        "orange": ((r - b > 60) & (r > g) & (g > b)).mean(),
        "bluish": ((b - r >= 15) & (b < 245)).mean(),
    }


def _scene_is_drawn(p: dict) -> bool:
    return p["drawn"] > 0.02 and p["orange"] > 0.002 and p["bluish"] > 0.01


def _screenshot(chromium: str, url: str, profile: Path, timeout: float = 120.0) -> bytes:
    """Open ``url`` in headless Chromium and screenshot it (DevTools protocol) once the scene is
    drawn, or at ``timeout``. (A one-shot ``--screenshot`` has no way to wait for the scene: with a
    virtual time budget it often hung while the viewer streamed its animation.)"""
    from websockets.sync.client import connect

    cmd = [
        chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={profile}", "--window-size=1280,800", "--remote-debugging-port=0", "about:blank",
    ]  # fmt: skip
    browser = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in browser.stderr:  # "DevTools listening on ws://127.0.0.1:<port>/devtools/browser/<id>"
            if "DevTools listening on" in line:
                port = int(line.split("ws://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
                break
        else:
            raise RuntimeError("chromium exited before it opened its DevTools port")
        threading.Thread(target=browser.stderr.read, daemon=True).start()  # keep the pipe drained
        page = next(t for t in httpx.get(f"http://127.0.0.1:{port}/json/list", timeout=10).json() if t["type"] == "page")
        with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=10) as ws:
            ids = iter(range(1, 1_000_000))

            def call(method: str, **params):
                i = next(ids)
                ws.send(json.dumps({"id": i, "method": method, "params": params}))
                while True:  # skip events until the reply
                    msg = json.loads(ws.recv(timeout=60))
                    if msg.get("id") == i:
                        if "error" in msg:
                            raise RuntimeError(f"{method}: {msg['error']}")
                        return msg["result"]

            call("Emulation.setDeviceMetricsOverride", width=1280, height=800, deviceScaleFactor=1, mobile=False)
            call("Page.navigate", url=url)
            deadline = time.monotonic() + timeout
            png = None
            while True:
                try:
                    png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                except RuntimeError:  # the page is still being swapped in by the navigation
                    pass
                if png is not None and (_scene_is_drawn(_picture(png)) or time.monotonic() > deadline):
                    return png
                if time.monotonic() > deadline:
                    raise RuntimeError(f"chromium took no screenshot of {url} within {timeout:.0f} s")
                time.sleep(0.5)
    finally:
        browser.kill()
        browser.wait()


def test_viewer_shows_robot_and_plan_in_a_real_browser(tmp_path):
    chromium = _need_chromium()
    with running_server(tmp_path / "data", viewer=True, demo=True) as (base, viewer_port):
        with Client(base) as client:
            state = client.viewer_state()
            assert state["plan_id"] and state["robot"] == "iiwa14"
            assert "robot:iiwa14" in state["nodes"] and "path" in state["nodes"] and "obstacle:crate" in state["nodes"]
            # A second plan: the viewer follows it, and saw the optimizer's iterates live.
            body = json.loads(scene_path("shelf").read_text())
            result = client.plan_problem(body, "iiwa14")
            assert result.success
            state = client.viewer_state()
            assert state["plan_id"] == result.id and "obstacle:board_middle" in state["nodes"]
            assert state["progress_messages"] >= 2
            first = client.plans()["items"][-1]["id"]  # the demo plan, shown again on request
            assert client.show(first)["plan_id"] == first and "obstacle:crate" in client.viewer_state()["nodes"]
            # A plan holding an object: the viewer draws it with the link that holds it.
            iiwa = armopt.load_robot(*armopt.assets.robot_paths("iiwa14"))
            rod = armopt.AttachedObject("rod", iiwa.tip_link, "cylinder", radius=0.02, length=0.2, position=(0, 0, 0.1))
            q = np.array(iiwa.named_states["ready"], dtype=float)
            held = client.plan("iiwa14", q, armopt.JointGoal(q + 0.3), attached=[rod])
            assert held.success, held.message
            client.show(held.id)
            assert "attached:rod" in client.viewer_state()["nodes"]
            client.show(first)
        png = _screenshot(chromium, f"http://127.0.0.1:{viewer_port}/", tmp_path / "profile")
    (tmp_path / "viewer.png").write_bytes(png)  # kept for a look when the test fails
    p = _picture(png)
    assert p["shape"][0] >= 700 and p["shape"][1] >= 1200
    assert p["drawn"] > 0.02, f"the 3D canvas is blank ({p['drawn']:.1%} drawn)"
    # The iiwa14's orange links and the obstacles' blue-grey must both be in the picture.
    assert p["orange"] > 0.002, f"no robot colour in the picture ({p['orange']:.3%})"
    assert p["bluish"] > 0.01, f"no obstacle colour in the picture ({p['bluish']:.3%})"


def test_a_dead_viewer_gets_a_503_and_plans_go_on(tmp_path):
    with running_server(tmp_path / "data", viewer=True) as (base, _):
        with Client(base) as client:
            pid = client.viewer_state()["pid"]
            os.kill(pid, 9)
            deadline = time.monotonic() + 10
            while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            r = httpx.get(base + "/v1/viewer", timeout=10)
            assert r.status_code == 503 and "viewer process has ended" in r.json()["detail"]
            result = client.plan_problem(json.loads(scene_path("table").read_text()), "iiwa14")
            assert result.success and client.get_plan(result.id).id == result.id


def test_two_armed_group_over_http_and_registration_that_names_what_is_missing(server, tmp_path):
    """Baxter uploaded as the URDF names its files; a bench problem's joint_names (both arms) is
    the group, its goal.poses one pose per gripper. A robot with a visual mesh left out is a 422
    that names the mesh, and no error carries a path of the server's."""
    need_bench()
    base, data = server
    baxter = BENCH / "robots" / "baxter_mbm"
    problem = json.loads(next((BENCH / "mbm" / "baxter_dev").glob("*/0003.json")).read_text())
    with Client(base) as client:
        info = client.register_robot("baxter_mbm", baxter / "baxter.urdf", baxter / "baxter.srdf", baxter)
        assert info["joint_names"] == [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]  # the SRDF's default group
        both = client.plan_problem(problem, "baxter_mbm")
        assert both.success, both.message
        assert both.joint_names == problem["joint_names"] and both.waypoints.shape[1] == 14
        poses = client.plan_problem(problem, "baxter_mbm", goal_kind="pose")
        assert poses.success, poses.message
    p = armopt.load_problem(next((BENCH / "mbm" / "baxter_dev").glob("*/0003.json")))
    checker = armopt.CollisionChecker(p.robot, p.scene)
    for plan in (both, poses):
        assert checker.check_path(plan.waypoints).collision_free and checker.check_trajectory(plan.trajectory).collision_free
    for g in p.goal_poses:
        T = p.robot.fk(poses.waypoints[-1], g.frame)
        assert np.linalg.norm(T[:3, 3] - g.position) <= 5e-3
    # A visual mesh left out of the upload.
    urdf = (BENCH / "robots" / "panda_mbm" / "panda.urdf").read_text()
    from armopt.robot_files import referenced_files

    found = referenced_files(BENCH / "robots" / "panda_mbm" / "panda.urdf", [BENCH / "robots" / "panda_mbm"])
    files = {k: base64.b64encode(v.read_bytes()).decode() for k, v in found.files.items() if "visual" not in k}
    body = {"id": "panda_no_visuals", "urdf": urdf, "files": files}
    r = httpx.post(f"{base}/v1/robots", json=body, timeout=60)
    assert r.status_code == 422 and "were not uploaded" in r.json()["detail"] and "visual" in r.json()["detail"]
    assert str(data) not in r.text and "/tmp" not in r.text
    body["files"] = {k: v for k, v in files.items() if "link0" not in k}  # a collision mesh too
    r = httpx.post(f"{base}/v1/robots", json=body, timeout=60)
    assert r.status_code == 422 and str(data) not in r.text and ".staging" not in r.text, r.text


def test_path_constraints_and_per_axis_goals_round_trip(server):
    base, _ = server
    iiwa = armopt.load_robot(*armopt.assets.robot_paths("iiwa14"))
    start = np.array(iiwa.named_states["ready"], dtype=float)
    goal = start.copy()
    goal[[0, 6]] += [0.6, 1.5]
    T0 = iiwa.fk(start)
    level = armopt.PoseConstraint(quaternion_wxyz=armopt.matrix_to_pose(T0)[1], orientation_tolerance=(0.3, 0.3, np.inf))
    with Client(base) as client:
        free = client.plan("iiwa14", start, armopt.JointGoal(goal))
        res = client.plan("iiwa14", start, armopt.JointGoal(goal), constraints=[level])
        assert free.success and res.success, res.message
        t = np.linspace(0, res.trajectory.duration, 2000)
        er = armopt.ik.pose_errors(iiwa.fk(res.trajectory.sample(t)[0]), T0)[1]
        assert np.abs(er[:, :2]).max() <= 0.3
        tight = armopt.PoseConstraint(quaternion_wxyz=(0.0, 1.0, 0.0, 0.0), orientation_tolerance=(0.01, 0.01, np.inf))
        bad = client.plan("iiwa14", start, armopt.JointGoal(goal), constraints=[tight])
        assert bad.status is armopt.PlanStatus.CONSTRAINT_VIOLATED and "start violates" in bad.message
        T_goal = iiwa.fk(goal)
        pos, quat = armopt.matrix_to_pose(T_goal)
        partial = client.plan("iiwa14", start, armopt.PoseGoal(None, pos, quat, (0.003, 0.003, 0.003), (0.02, 0.02, np.inf)))
        assert partial.success, partial.message
        ep, er = armopt.ik.pose_errors(iiwa.fk(partial.waypoints[-1]), T_goal)
        assert np.all(np.abs(ep) <= 0.003) and np.all(np.abs(er[:2]) <= 0.02)
        with pytest.raises(BadRequestError, match="kind"):
            client.plan("iiwa14", start, armopt.JointGoal(goal), constraints=[{"kind": "circle"}])
        with pytest.raises(BadRequestError, match="needs a quaternion_wxyz"):
            client.plan("iiwa14", start, armopt.JointGoal(goal), constraints=[{"kind": "pose", "orientation_tolerance": [0.1, 0.1, None]}])


def test_attached_objects_round_trip_in_plan_ik_and_check(server):
    base, _ = server
    iiwa = armopt.load_robot(*armopt.assets.robot_paths("iiwa14"))
    q = np.array(iiwa.named_states["ready"], dtype=float)
    tip = iiwa.tip_link
    T = iiwa.fk(q)
    rod = armopt.AttachedObject("rod", tip, "cylinder", radius=0.02, length=0.3, position=(0, 0, 0.2))
    end = T @ armopt.pose_to_matrix((0, 0, 0.34))  # just past the rod's far end, 0.19 m beyond the flange
    block = [{"name": "block", "shape": "box", "size": [0.05, 0.05, 0.05], "position": end[:3, 3].tolist()}]
    with Client(base) as client:
        assert client.check("iiwa14", q=q, obstacles=block)["in_collision"] is False  # the bare arm clears it
        hit = client.check("iiwa14", q=q, obstacles=block, attached=[rod])
        assert hit["in_collision"] is True and any(c["link"] == "rod" and c["other"] == "block" for c in hit["contacts"])
        path = client.check("iiwa14", path=[q, q + 0.01], obstacles=block, attached=[rod])
        assert path["collision_free"] is False
        pos, quat = armopt.matrix_to_pose(T)
        ik = client.ik("iiwa14", pos, quat, obstacles=block, attached=[rod], n_solutions=1)
        if ik.success:  # any solution it gives keeps the rod off the block
            assert not armopt.CollisionChecker(armopt.attached.robot_with(iiwa, [rod]), armopt.Scene.from_obstacles(block)).in_collision(
                ik.q
            )
        res = client.plan("iiwa14", q, armopt.JointGoal(q + 0.2), obstacles=block, attached=[rod])
        assert res.status is armopt.PlanStatus.START_IN_COLLISION and "rod" in res.message
        padded = [{**block[0], "position": (T @ armopt.pose_to_matrix((0, 0, 0.45)))[:3, 3].tolist(), "padding": 0.2}]
        assert client.check("iiwa14", q=q, obstacles=padded, attached=[rod])["in_collision"] is True
        with pytest.raises(BadRequestError, match="unknown link 'nowhere'"):
            client.check("iiwa14", q=q, attached=[armopt.AttachedObject("x", "nowhere", "sphere", radius=0.1)])
        with pytest.raises(BadRequestError, match="unknown collision link 'nowhere'"):
            client.plan("iiwa14", q, armopt.JointGoal(q + 0.2), options=armopt.PlanOptions(link_padding={"nowhere": 0.1}))


def test_the_viewer_shows_a_plan_of_another_group_than_the_registered_one(tmp_path):
    """A plan whose request names its own group (joint_names, fixed_joints) is drawn with that
    group: the viewer answered 503 ('q must have shape (k, 7); got (201, 3)') before."""
    with running_server(tmp_path / "data", viewer=True) as (base, _):
        with Client(base) as client:
            names = ["iiwa_joint_1", "iiwa_joint_2", "iiwa_joint_3"]
            plan = client.plan(
                "iiwa14", [0.0, 0.3, 0.0], armopt.JointGoal([0.5, 0.4, 0.1]), joint_names=names, fixed_joints={"iiwa_joint_4": -1.0}
            )
            assert plan.success, plan.message
            assert client.show(plan.id)["plan_id"] == plan.id
            assert client.viewer_state()["plan_id"] == plan.id

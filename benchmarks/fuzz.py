"""The service under attack and fault (issue 16): figures.

    python benchmarks/fuzz.py [--max-examples 120] [--rounds 5] [--plans 100] [--skip fuzz,bad,kill,token,time]

1. Schemathesis, every check over every operation of ``/openapi.json`` (examples, coverage,
   fuzzing and stateful phases; ``benchmarks/schemathesis.toml``): requests sent (HAR), server
   errors (5xx) and replies that violate the schema, and tracebacks in the server's log.
2. The inputs that once got a bare 500 or wedged the pool, each once, then the wedge sequence
   (deep nesting, negative time limit) 10 times over on 1 solver, then a plan: statuses.
3. kill -9 of the whole service during ``--plans`` concurrent plans, ``--rounds`` times on one data
   dir: plans answered before the kill, how many of them ``GET /v1/plans/{id}`` finds after a
   restart, and SQLite's ``PRAGMA integrity_check``.
4. With ``ARMOPT_TOKEN``: every route of the API and the viewer's page, files and websocket,
   without the token, with a wrong one: how many answer anything but 401 (health aside).
5. Time limits on the largest plans the limits allow (256 waypoints, 256 obstacles, 64
   initializations): reply time over ``options.time_limit``, over HTTP.

Only loopback addresses; the servers run as ``armopt serve`` subprocesses with temporary data dirs.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from _common import REPO

sys.path.insert(0, str(REPO))
import armopt  # noqa: E402
from armopt.assets import robot_paths  # noqa: E402
from tests.test_attack import BAD_INPUTS, _nested, _plan_body  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(data: Path, port: int, workers: int = 2, viewer_port: int | None = None, token: str | None = None, log: Path | None = None):
    args = [sys.executable, "-m", "armopt.cli", "serve", "--port", str(port), "--data-dir", str(data), "--workers", str(workers)]
    args += ["--viewer-port", str(viewer_port)] if viewer_port else ["--no-viewer"]
    args += ["--no-demo", "--log-level", "warning"]
    env = {k: v for k, v in os.environ.items() if k != "ARMOPT_TOKEN"}
    if token:
        env["ARMOPT_TOKEN"] = token
    out = open(log, "w") if log else subprocess.DEVNULL
    proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        if proc.poll() is not None:
            raise SystemExit("the server exited at start")
        time.sleep(0.2)
    proc.kill()
    raise SystemExit("the server did not start")


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        print("  !! SIGTERM did not stop the service within 30 s")


def fuzz(tmp: Path, max_examples: int) -> None:
    print("== 1. Schemathesis, all checks, every operation")
    port, vport = _port(), _port()
    log = tmp / "fuzz-server.log"
    proc = start(tmp / "fuzz", port, viewer_port=vport, log=log)
    st = shutil.which("schemathesis", path=str(Path(sys.executable).parent)) or "schemathesis"
    cmd = [st, "--config-file", str(REPO / "benchmarks" / "schemathesis.toml"), "run", f"http://127.0.0.1:{port}/openapi.json"]
    cmd += [
        "--checks",
        "all",
        "--max-response-time",
        "33",
        "--max-examples",
        str(max_examples),
        "--request-timeout",
        "120",
        "--workers",
        "2",
    ]
    cmd += ["--report", "json,har", "--report-dir", str(tmp / "report")]
    print("  $", " ".join(cmd))
    t0 = time.monotonic()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)  # (its cache goes there)
    elapsed = time.monotonic() - t0
    health = httpx.get(f"http://127.0.0.1:{port}/v1/health").json()
    stop(proc)
    report = json.loads(next((tmp / "report").glob("json-*.json")).read_text())
    har = json.loads(next((tmp / "report").glob("har-*.json")).read_text())["log"]["entries"]
    statuses = collections.Counter(e["response"]["status"] for e in har)
    classes = collections.Counter(f"{s // 100}xx" for s in statuses.elements())
    failures = report["failures"]
    schema = [f for f in failures if "schema" in json.dumps(f).lower() and "conformance" in json.dumps(f).lower()]
    tracebacks = log.read_text().count("Traceback")
    print(
        f"  {report['operations']['tested']}/{report['operations']['total']} operations, {report['test_cases']['generated']} test cases, {len(har)} requests in {elapsed:.0f} s"
    )
    print(f"  replies: {dict(sorted(classes.items()))}; 5xx: {sum(v for k, v in statuses.items() if k >= 500)}")
    print(f"  failures (all checks): {len(failures)}; of them schema violations: {len(schema)}; errors: {len(report['errors'])}")
    print(f"  tracebacks in the server log: {tracebacks}; health after: {health}")
    if failures or report["errors"]:
        print(out.stdout[-6000:])


def bad_inputs(tmp: Path) -> None:
    print("== 2. The once-fatal inputs, then the wedge sequence (1 solver)")
    port = _port()
    proc = start(tmp / "bad", port, workers=1)
    base = f"http://127.0.0.1:{port}"
    try:
        for name, method, path, body, _, _ in BAD_INPUTS:
            kwargs = {"content": body, "headers": {"content-type": "application/json"}} if isinstance(body, bytes) else {"json": body}
            t0 = time.monotonic()
            r = httpx.request(method, base + path, timeout=120, **kwargs)
            print(f"  {r.status_code} in {time.monotonic() - t0:5.2f} s  {name}: {r.json()['detail'][:110]}")
        # A chunked 210 MB body.
        chunk, t0 = b"x" * (1 << 20), time.monotonic()
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
            try:
                for _ in range(210):
                    s.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
                s.sendall(b"0\r\n\r\n")
            except OSError:
                pass
            s.settimeout(60)
            line = s.recv(4096).decode(errors="replace").splitlines()[0]
        print(f"  {line.split()[1]} in {time.monotonic() - t0:5.2f} s  210 MB chunked body")
        codes = collections.Counter()
        for _ in range(10):
            for body in ({**_plan_body(), "source": _nested(600)}, _plan_body(time_limit=-31), {**_plan_body(), "source": _nested(300)}):
                codes[httpx.post(base + "/v1/plan", json=body, timeout=120).status_code] += 1
        r = httpx.post(base + "/v1/plan", json=_plan_body(), timeout=120)
        print(
            f"  wedge sequence x10: {dict(codes)}; then a plan: {r.status_code} {r.json().get('status')}; health {httpx.get(base + '/v1/health').json()}"
        )
    finally:
        stop(proc)


def kill_rounds(tmp: Path, rounds: int, n: int) -> None:
    print(f"== 3. kill -9 of the service during {n} concurrent plans, {rounds} rounds")
    data, port = tmp / "kill", _port()
    base = f"http://127.0.0.1:{port}"
    rng = np.random.default_rng(16)
    all_answered: list[str] = []
    for k in range(rounds):
        proc = start(data, port)
        answered, failed = [], collections.Counter()
        lock = threading.Lock()

        client = httpx.Client(limits=httpx.Limits(max_connections=n), timeout=120)  # one pool: no TLS setup per thread

        def one(i: int, answered=answered, failed=failed, lock=lock, k=k, client=client) -> None:
            try:
                r = client.post(base + "/v1/plan", json=_plan_body(seed=1000 * k + i))
                with lock:
                    if r.status_code == 200:
                        answered.append(r.json()["id"])
                    else:
                        failed[r.status_code] += 1
            except httpx.HTTPError as exc:
                with lock:
                    failed[type(exc).__name__] += 1

        threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        target = int(rng.integers(5, n // 2))  # kill once this many replies arrived: in the middle of the burst
        t0 = time.monotonic()
        while len(answered) < target and time.monotonic() - t0 < 60:
            time.sleep(0.002)
        wait = time.monotonic() - t0
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        for t in threads:
            t.join()
        client.close()
        db = sqlite3.connect(data / "armopt.sqlite3")
        integrity = db.execute("PRAGMA integrity_check").fetchone()[0]
        db.close()
        all_answered += answered
        proc = start(data, port)
        found = sum(httpx.get(f"{base}/v1/plans/{i}", timeout=30).status_code == 200 for i in all_answered)
        total = httpx.get(base + "/v1/plans", params={"limit": 1}).json()["total"]
        stop(proc)
        print(
            f"  round {k + 1}: killed after {wait:.1f} s; {len(answered)} answered, {dict(failed)} not; "
            f"after restart {found}/{len(all_answered)} answered so far found (store holds {total}); integrity_check: {integrity}"
        )


def token(tmp: Path) -> None:
    print("== 4. With ARMOPT_TOKEN: every route on both ports without it")
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    secret = "fuzz-" + os.urandom(8).hex()
    port, vport = _port(), _port()
    proc = start(tmp / "token", port, viewer_port=vport, token=secret)
    base = f"http://127.0.0.1:{port}"
    try:
        doc = httpx.get(base + "/openapi.json", headers={"Authorization": f"Bearer {secret}"}).json()
        tried = answered = 0
        for path, ops in doc["paths"].items():
            for method in ops:
                for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": secret}):
                    r = httpx.request(method, base + path.replace("{plan_id}", "x"), json={}, headers=headers)
                    if path != "/v1/health":
                        tried += 1
                        answered += r.status_code != 401
        for path in ("/docs", "/redoc", "/openapi.json", "/nowhere"):
            tried += 1
            answered += httpx.get(base + path).status_code != 401
        print(f"  API port: {tried} requests without a valid token, {answered} answered other than 401")
        vtried = vanswered = 0
        for path in ("/", "/index.html", "/?token=wrong", "/assets/index.js", "/manifest.json", "/favicon.ico"):
            vtried += 1
            vanswered += httpx.get(f"http://127.0.0.1:{vport}{path}").status_code != 401
        vtried += 1
        try:
            with connect(f"ws://127.0.0.1:{vport}/", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10):
                vanswered += 1
        except InvalidStatus:
            pass
        ok = httpx.get(f"http://127.0.0.1:{vport}/?token={secret}").status_code
        print(
            f"  viewer port: {vtried} requests (page, files, websocket) without the token, {vanswered} answered other than 401; with ?token=: {ok}"
        )
    finally:
        stop(proc)


def time_limits(tmp: Path) -> None:
    print("== 5. Time limits on the largest plans the limits allow (reply time / time_limit, over HTTP)")
    robot = armopt.load_robot(*robot_paths("iiwa14"))
    rng = np.random.default_rng(0)
    start_q, goal_q = np.array(_plan_body()["start"]), np.array(_plan_body()["goal"]["joints"])
    obstacles = []
    while len(obstacles) < 256:
        ob = {"name": f"b{len(obstacles)}", "shape": "box", "size": [0.04] * 3, "position": rng.uniform([-1, -1, 0], [1, 1, 1.2]).tolist()}
        c = armopt.CollisionChecker(robot, armopt.Scene.from_obstacles([ob]))
        if c.min_distance(start_q) > 0.05 and c.min_distance(goal_q) > 0.05:
            obstacles.append(ob)
    port = _port()
    proc = start(tmp / "time", port)
    base = f"http://127.0.0.1:{port}"
    try:
        for n_wp, n_ob, limit in ((256, 256, 1.0), (256, 256, 3.0), (128, 128, 0.5), (64, 256, 2.0), (256, 64, 1.0), (32, 32, 0.2)):
            body = {**_plan_body(n_waypoints=n_wp, time_limit=limit, max_initializations=64), "obstacles": obstacles[:n_ob]}
            t0 = time.perf_counter()
            r = httpx.post(base + "/v1/plan", json=body, timeout=120)
            dt = time.perf_counter() - t0
            print(
                f"  {n_wp:3d} waypoints, {n_ob:3d} obstacles, time_limit {limit:3.1f} s: {r.status_code} {r.json().get('status')} in {dt:.2f} s = {dt / limit:.3f} x"
            )
        body = {
            "robot": "iiwa14",
            "target": {"position": [3.0, 0, 0.5]},
            "n_solutions": 32,
            "options": {"max_attempts": 1000, "max_iterations": 10000},
        }
        t0 = time.perf_counter()
        r = httpx.post(base + "/v1/ik", json=body, timeout=120)
        print(
            f"  IK, unreachable target, 32 solutions x 1000 attempts x 10000 iterations: {r.status_code} in {time.perf_counter() - t0:.1f} s (route limit 30 s)"
        )
    finally:
        stop(proc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--max-examples", type=int, default=120, help="Schemathesis examples per operation and phase")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--plans", type=int, default=100)
    parser.add_argument("--skip", default="", help="comma-separated: fuzz,bad,kill,token,time")
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "fuzz" not in skip:
            fuzz(tmp, args.max_examples)
        if "bad" not in skip:
            bad_inputs(tmp)
        if "kill" not in skip:
            kill_rounds(tmp, args.rounds, args.plans)
        if "token" not in skip:
            token(tmp)
        if "time" not in skip:
            time_limits(tmp)


if __name__ == "__main__":
    main()

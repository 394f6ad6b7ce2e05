"""The service's overhead and throughput.

    python benchmarks/service.py [--problems DIR] [--limit 3]

1. Latency: every dev problem planned in-process (``armopt.plan``), then the same problem over
   HTTP (``POST /v1/plan`` through ``armopt.client``, one worker); the overhead is HTTP minus the
   server's own plan time for the same request, p50/p95 over problems. Once without the viewer and
   once with it (as ``armopt serve`` runs by default).
   Beside it, a tiny request through the solver pool sent back to back and after 100 ms idle: the
   difference is what waking the sleeping processes costs on this machine, paid by every plan.
2. Throughput: plans per second with 1 and 2 worker processes, 2 clients sending concurrently.

The server runs as ``armopt serve`` in a subprocess on a free loopback port, with a temporary data dir.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from _common import BENCH, DEV_PROBLEMS, problem_files

import armopt
from armopt.client import Client, ConnectionFailed


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(data: Path, workers: int, viewer: bool = False):
    port = _port()
    view = ["--viewer-port", str(_port())] if viewer else ["--no-viewer"]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "armopt.cli",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(data),
            "--workers",
            str(workers),
            *view,
            "--no-demo",
            "--log-level",
            "warning",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            Client(base, timeout=1).health()
            return proc, base
        except ConnectionFailed:
            time.sleep(0.2)
    proc.kill()
    raise SystemExit("server did not start")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--limit", type=int, default=3, help="problems per scene")
    args = parser.parse_args()
    per = defaultdict(list)
    for f in problem_files(args.problems):
        per[f.parent.name].append(f)
    files = [f for fs in per.values() for f in fs[: args.limit]]
    panda = BENCH / "robots" / "panda_mbm"
    with tempfile.TemporaryDirectory() as tmp:
        print(f"armopt {armopt.__version__} service, {len(files)} dev problems, 1 worker")
        for viewer in (False, True):
            proc, base = _start(Path(tmp) / f"d{int(viewer)}", 1, viewer)
            try:
                client = Client(base)
                client.register_robot("panda_mbm", panda / "panda.urdf", panda / "panda.srdf", panda)
                local, remote, server_side = [], [], []
                for f in files:
                    p = armopt.load_problem(f)
                    t0 = time.perf_counter()
                    armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints))
                    local.append(time.perf_counter() - t0)
                    body = json.loads(f.read_text())
                    t0 = time.perf_counter()
                    r = client.plan_problem(body, "panda_mbm")
                    remote.append(time.perf_counter() - t0)
                    server_side.append(r.diagnostics.times["total"])
                over = (np.array(remote) - np.array(server_side)) * 1e3
                tag = "viewer on" if viewer else "no viewer"
                if not viewer:
                    print(f"  in-process plan      p50 {np.median(local) * 1e3:7.1f} ms   p95 {np.percentile(local, 95) * 1e3:7.1f} ms")
                print(
                    f"  over HTTP            p50 {np.median(remote) * 1e3:7.1f} ms   p95 {np.percentile(remote, 95) * 1e3:7.1f} ms   ({tag})"
                )
                print(
                    f"  HTTP overhead        p50 {np.median(over):7.1f} ms   p95 {np.percentile(over, 95):7.1f} ms   ({tag}: HTTP round trip minus the server's plan time)"
                )
                if viewer:
                    continue
                # The same tiny pool request back to back and after the machine idled: on a VM whose idle
                # vCPUs halt, every process and thread that slept during a solve pays a wake-up.
                for pause in (0.0, 0.1):
                    ts = []
                    for _ in range(30):
                        time.sleep(pause)
                        t0 = time.perf_counter()
                        client.time_parameterize([[0.0], [1.0]], vmax=1.0, amax=1.0)
                        ts.append(time.perf_counter() - t0)
                    print(f"  tiny pool request    p50 {np.median(ts) * 1e3:7.1f} ms   after {pause * 1e3:.0f} ms idle")
            finally:
                proc.terminate()
                proc.wait()
        for workers in (1, 2):
            proc, base = _start(Path(tmp) / f"t{workers}", workers)
            try:
                Client(base).register_robot("panda_mbm", panda / "panda.urdf", panda / "panda.srdf", panda)
                bodies = [json.loads(f.read_text()) for f in files]
                for b in bodies:
                    b["robot"] = "panda_mbm"
                lock, queue = threading.Lock(), list(bodies) * 2

                def run(lock=lock, queue=queue, base=base):
                    with Client(base, timeout=300) as c:
                        while True:
                            with lock:
                                if not queue:
                                    return
                                body = queue.pop()
                            c.plan_problem(body, "panda_mbm")

                t0 = time.perf_counter()
                threads = [threading.Thread(target=run) for _ in range(2)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                dt = time.perf_counter() - t0
                print(f"  throughput           {2 * len(bodies) / dt:7.2f} plans/s with {workers} worker(s), 2 concurrent clients")
            finally:
                proc.terminate()
                proc.wait()


if __name__ == "__main__":
    main()

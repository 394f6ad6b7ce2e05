"""The ``armopt`` command."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    """Load a bundled robot and scene and print collision figures."""
    from armopt import CollisionChecker, load_problem
    from armopt.assets import scene_path
    from armopt.errors import InvalidInputError

    problem = load_problem(scene_path(args.scene))
    robot, scene, goal = problem.robot, problem.scene, problem.goal_joints
    if goal is None:
        raise InvalidInputError(f"scene {args.scene!r} has no joint goal; the demo checks the straight line to one")
    checker = CollisionChecker(robot, scene)
    print(f"robot   {robot.name}: {robot.n} joints {robot.joint_names}")
    print(f"scene   {args.scene}: {len(scene)} obstacles {scene.names}")
    print(
        f"bodies  {len(set(checker.link_names))} links in {len(checker.link_names)} convex pieces, {len(set(checker.self_pairs))} self-collision link pairs ({len(checker.self_pairs)} piece pairs)"
    )
    for label, q in (("start", problem.start), ("goal", goal)):
        print(f"{label:7} min distance {checker.min_distance(q) * 1000:7.1f} mm, in collision: {checker.in_collision(q)}")
    line = np.linspace(problem.start, goal, args.waypoints)
    check = checker.check_path(line)
    verdict = (
        "collision-free"
        if check.collision_free
        else f"collides on segment {check.segment} ({check.bodies[0]} – {check.bodies[1]})"
        if check.bodies
        else "undecided"
    )
    print(f"line    straight joint-space line start → goal: {verdict}")
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        dist = checker.trajectory_distances(line)
        times.append(time.perf_counter() - t0)
    print(
        f"eval    {args.waypoints} waypoints, discrete + swept: median {np.median(times) * 1e3:.2f} ms, "
        f"{dist.pairs_evaluated} narrow-phase pairs, {len(dist.discrete)} + {len(dist.swept)} within {checker.max_distance} m"
    )
    return 0


def _serve(args: argparse.Namespace) -> int:
    from pathlib import Path

    from armopt_server import serve

    # Say what is wrong with --store or --ray here, as an error, rather than as a traceback from
    # the app's start-up (the service then reuses the Ray connection made here).
    if args.store:
        from armopt_server.store import open_store

        open_store(Path(args.data_dir), args.store).close()
    if args.ray:
        from armopt.batch import ray_connect

        ray_connect(None if args.ray == "local" else args.ray, args.workers)

    serve(
        args.host,
        args.port,
        None if args.no_viewer else args.viewer_port,
        args.data_dir,
        args.workers,
        demo=not args.no_demo,
        log_level=args.log_level,
        viewer_host=args.viewer_host,
        store=args.store,
        ray=args.ray,
    )
    return 0


def _load_bench(path: str) -> dict:
    import json

    from armopt.errors import ProblemFileError

    try:
        return json.loads(open(path).read())
    except (OSError, ValueError) as exc:
        raise ProblemFileError(f"cannot read problem {path}: {exc}") from exc


def _summary(result, elapsed: float) -> str:
    d = result.diagnostics
    dur = f"{result.duration:.2f} s" if result.trajectory is not None else "-"
    ident = f"id {result.id}  " if getattr(result, "id", "") else ""
    return (
        f"{ident}{'success' if result.success else 'FAILED'}: {result.status.value}  —  {result.message}\n"
        f"  plan time {elapsed * 1000:.0f} ms, {d.iterations} QP solves, {len(d.attempts)} initialization(s), "
        f"path {d.path_length:.2f} rad, trajectory duration {dur} ({d.timing})"
    )


def _plan(args: argparse.Namespace) -> int:
    import armopt

    t0 = time.perf_counter()
    result: armopt.PlanResult  # a RemotePlan from a server
    if args.server and args.root:
        raise armopt.InvalidInputError("--root is for planning here: with --server the robot is the one registered there (--robot)")
    if args.server:
        from armopt.client import Client

        problem = _load_bench(args.file)
        robot = args.robot or _guess_robot_id(problem)
        with Client(args.server, token=os.environ.get("ARMOPT_TOKEN")) as client:
            result = client.plan_problem(problem, robot, args.goal)
    else:
        p = armopt.load_problem(args.file, root=args.root)
        result = armopt.plan(p.robot, p.scene, p.start, p.goal(args.goal))
    print(_summary(result, time.perf_counter() - t0))
    return 0 if result.success else 1


def _register(args: argparse.Namespace) -> int:
    """Upload a robot to a server; by default wait until its collision geometry is built (progress on stderr)."""
    from armopt.client import Client

    if not args.verbose:
        logging.getLogger("armopt.client").setLevel(logging.INFO)  # the build's progress
    extra = {k: v for k, v in (("base_link", args.base_link), ("tip_link", args.tip_link)) if v}
    if args.derive_srdf:
        extra["derive_srdf"] = True
    with Client(args.server, token=os.environ.get("ARMOPT_TOKEN")) as client:
        info = client.register_robot(
            args.id, args.urdf, args.srdf, args.package_dir or [], wait=not args.no_wait, wait_timeout=args.timeout, **extra
        )
    print(
        f"robot {info['id']}: {len(info['joint_names'])} joints {info['joint_names']}, tip {info['tip_link']}, "
        f"geometry {info.get('geometry', 'ready')}"
    )
    return 0


def _batch_files(paths: list[str]) -> list[str]:
    from pathlib import Path

    from armopt.errors import ProblemFileError

    files = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            found = sorted(str(f) for f in path.glob("**/*.json"))
            if not found:
                raise ProblemFileError(f"no problem files (*.json) under {p}")
            files += found
        elif path.is_file():
            files.append(str(path))
        else:
            raise ProblemFileError(f"no such problem file or folder: {p}")
    return files


def _read_finished(out) -> dict[str, dict]:
    """The problems an earlier run of this batch finished (key -> status and success), from the
    results file; a last line cut short by an interruption is dropped from the file."""
    import orjson

    finished: dict[str, dict] = {}
    if not out.is_file():
        return finished
    data = out.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):  # the line being written when the run was stopped
        with open(out, "r+b") as f:
            f.truncate(end)
    for line in data[:end].splitlines():
        try:
            rec = orjson.loads(line)
            finished[rec["problem"]] = {"success": bool(rec["success"]), "status": str(rec["status"])}
        except (orjson.JSONDecodeError, KeyError, TypeError):
            continue  # not one of ours: planned again
    return finished


def _batch(args: argparse.Namespace) -> int:
    from collections import Counter
    from pathlib import Path

    import orjson

    from armopt.batch import plan_many, problem_key

    files = _batch_files(args.problems)
    out = Path(args.out)
    finished = _read_finished(out)
    keys = {problem_key(f, i): f for i, f in enumerate(dict.fromkeys(files))}
    todo = [f for k, f in keys.items() if k not in finished]
    resumed = len(keys) - len(todo)
    outcome = {k: v for k, v in finished.items() if k in keys}
    backend = "ray" if args.ray else "processes"
    workers = args.workers
    tty = sys.stderr.isatty()
    shown = [0.0]

    def progress(done: int, rate: float, final: bool = False) -> None:
        now = time.monotonic()
        if not final and not tty and now - shown[0] < 2.0:
            return
        shown[0] = now
        failed = sum(not v["success"] for v in outcome.values())
        left = len(todo) - done
        eta = f"{left / rate:.0f} s" if rate > 0 else "-"
        line = f"batch: {done + resumed}/{len(keys)} done ({resumed} resumed), {failed} failed, {rate:.1f} problems/s, ETA {eta}"
        print(("\r" + line + " " * 8) if tty else line, end="\n" if final or not tty else "", file=sys.stderr, flush=True)

    if resumed:
        print(f"batch: {resumed} of {len(keys)} problems already in {out}; planning the other {len(todo)}", file=sys.stderr)
    t0 = time.perf_counter()
    done, rate, interrupted = 0, 0.0, False
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "ab") as f:
        try:
            address = args.ray if args.ray != "local" else None
            for r in plan_many(todo, workers=workers, backend=backend, goal=args.goal, root=args.root, address=address):
                f.write(orjson.dumps(r.record, option=orjson.OPT_SERIALIZE_NUMPY) + b"\n")
                f.flush()
                outcome[r.problem] = {"success": r.success, "status": r.status}
                done += 1
                rate = done / max(r.elapsed, 1e-9)
                progress(done, rate)
        except KeyboardInterrupt:
            interrupted = True
    progress(done, rate, final=True)
    wall = time.perf_counter() - t0
    statuses = Counter(v["status"] for v in outcome.values() if not v["success"])
    ok = sum(v["success"] for v in outcome.values())
    why = f" ({', '.join(f'{k}: {n}' for k, n in sorted(statuses.items()))})" if statuses else ""
    print(
        f"batch: planned {done} problems in {wall:.1f} s on {workers or 'all'} {'Ray actors' if args.ray else 'worker processes'}; "
        f"{len(outcome)}/{len(keys)} in {out}: {ok} succeeded, {len(outcome) - ok} failed{why}",
        file=sys.stderr,
    )
    if interrupted:
        print("batch: interrupted; run the same command again to plan the rest", file=sys.stderr)
        return 130
    return 0 if ok == len(keys) else 1


def _guess_robot_id(problem: dict) -> str:
    from pathlib import Path

    spec = problem.get("robot")
    if isinstance(spec, str):
        return spec
    if isinstance(spec, dict) and "urdf" in spec:
        return Path(spec["urdf"]).stem
    from armopt.errors import InvalidInputError

    raise InvalidInputError("give --robot ID: the file names no robot the server could know")


def _view(args: argparse.Namespace) -> int:
    """Show a plan: a plan id from a server, or a problem file planned here."""
    import threading
    from pathlib import Path

    from armopt.client import Client

    if Path(args.target).is_file():
        import tempfile
        import uuid

        from armopt_server.registry import RobotRegistry
        from armopt_server.store import PlanStore
        from armopt_server.viewer import Viewer

        import armopt

        p = armopt.load_problem(args.target, root=args.root)
        result = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints))
        print(_summary(result, result.diagnostics.times.get("total", 0.0)))
        data = Path(tempfile.mkdtemp(prefix="armopt-view-"))
        registry, store = RobotRegistry(data), PlanStore(data)
        raw = _load_bench(args.target)
        rid = f"{p.robot.name}-{Path(args.target).stem}"
        from armopt_server.registry import RobotSpec

        registry.add(RobotSpec(rid, str(p.robot.source), p.robot.srdf_source, tuple(str(d) for d in p.robot.package_dirs)))
        pid = uuid.uuid4().hex[:12]
        store.put(pid, rid, {"obstacles": raw.get("obstacles", [])}, armopt.schema.dump(result))
        viewer = Viewer("127.0.0.1", args.viewer_port, registry, store)
        viewer.show(pid)
        print(f"viewer: http://127.0.0.1:{viewer.port}/  (Ctrl-C to quit)")
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            viewer.close()
        return 0
    with Client(args.server, token=os.environ.get("ARMOPT_TOKEN")) as client:
        state = client.show(args.target)
    print(f"the server's viewer now shows plan {args.target}: http://127.0.0.1:{state['port']}/")
    return 0


def _int_at_least(low: int):
    """An argparse type: an integer >= ``low`` (argparse prints the error and exits 2)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {value}")
        return value

    return parse


def _port(text: str) -> int:
    """An argparse type: a TCP port, 1-65535 (uvicorn would otherwise bind ``port % 65536``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a port number 1-65535; got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 1-65535; got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="armopt", description="armopt: trajectory optimization for robot arms")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level to stderr")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="load the bundled robot and scene and print collision figures")
    demo.add_argument("--scene", default="table", help="a bundled scene (table, shelf, ur5e_table)")
    demo.add_argument("--waypoints", type=_int_at_least(2), default=30)
    demo.add_argument("--repeats", type=_int_at_least(1), default=20)
    demo.set_defaults(func=_demo)
    serve = sub.add_parser("serve", help="run the REST service and the browser viewer")
    serve.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    serve.add_argument("--port", type=_port, default=8000)
    serve.add_argument("--viewer-port", type=_port, default=8080)
    serve.add_argument("--viewer-host", default="127.0.0.1", help="the viewer's bind address (default 127.0.0.1, whatever --host is)")
    serve.add_argument("--no-viewer", action="store_true")
    serve.add_argument("--data-dir", default="armopt-data", help="SQLite plan store and registered robots")
    serve.add_argument("--workers", type=_int_at_least(1), default=None, help="solver processes (default: one per core)")
    serve.add_argument("--no-demo", action="store_true", help="do not plan the bundled demo scene at start")
    serve.add_argument("--log-level", default="info")
    serve.add_argument(
        "--store", metavar="URL", help="keep plans and robots in PostgreSQL (postgresql://user:pass@host:port/db), shared by instances"
    )
    serve.add_argument("--ray", metavar="ADDRESS", help="solvers as Ray actors on this cluster: auto, host:port, ray://host:port or local")
    serve.set_defaults(func=_serve)
    plan = sub.add_parser("plan", help="plan a problem file (bench format) here or on a server")
    plan.add_argument("file")
    plan.add_argument("--server", help="e.g. http://127.0.0.1:8000 (token from $ARMOPT_TOKEN)")
    plan.add_argument("--robot", help="robot id on the server (default: the URDF file's name)")
    plan.add_argument("--goal", choices=["joints", "pose"], default="joints")
    plan.add_argument("--root", help="the bench folder robot paths are relative to (default: found above the file; not with --server)")
    plan.set_defaults(func=_plan)
    register = sub.add_parser("register", help="upload a robot (URDF, SRDF and the meshes they name) to a server")
    register.add_argument("id", help="the id to register it under")
    register.add_argument("urdf", help="the URDF file (in its ROS package tree, or with --package-dir)")
    register.add_argument("--srdf", help="its SRDF file")
    register.add_argument("--package-dir", action="append", help="a folder where package:// names are found (repeatable)")
    register.add_argument("--base-link")
    register.add_argument("--tip-link")
    register.add_argument("--derive-srdf", action="store_true", help="without --srdf: derive the disabled collision pairs on the server")
    register.add_argument("--server", default="http://127.0.0.1:8000", help="(token from $ARMOPT_TOKEN)")
    register.add_argument(
        "--no-wait", action="store_true", help="return once the server has checked the robot, before its geometry is built"
    )
    register.add_argument("--timeout", type=float, default=None, help="give up waiting for the geometry after this many seconds")
    register.set_defaults(func=_register)
    batch = sub.add_parser(
        "batch",
        help="plan many problem files in parallel, one JSON line per problem (resumes an interrupted run)",
        description="Plan every problem (bench format; a folder means every *.json under it), writing one JSON line "
        "per problem to --out as each finishes. Problems already in --out are not planned again. Exit status: "
        "0 all succeeded, 1 some failed, 130 interrupted.",
    )
    batch.add_argument("problems", nargs="+", metavar="PROBLEMS", help="problem files or folders")
    batch.add_argument("--out", required=True, help="results file (JSON lines), appended to")
    batch.add_argument("--workers", type=int, default=None, help="parallel workers (default: one per core, or the Ray cluster's CPUs)")
    batch.add_argument("--ray", metavar="ADDRESS", help="plan on a Ray cluster: auto, host:port, ray://host:port, or local")
    batch.add_argument("--goal", choices=["joints", "pose"], default="joints")
    batch.add_argument("--root", help="the bench folder robot paths are relative to (default: found above each file)")
    batch.set_defaults(func=_batch)
    view = sub.add_parser("view", help="show a problem file (planned here) or a server's plan id in the browser")
    view.add_argument("target", help="a problem file, or a plan id on --server")
    view.add_argument("--server", default="http://127.0.0.1:8000")
    view.add_argument("--viewer-port", type=_port, default=8081)
    view.add_argument("--root", help="for a problem file: the bench folder robot paths are relative to (default: found above it)")
    view.set_defaults(func=_view)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr)
    from armopt.errors import ArmoptError

    try:
        return int(args.func(args))
    except ArmoptError as exc:
        print(f"armopt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

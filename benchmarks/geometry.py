"""Link collision geometry against the exact meshes: false verdicts, load times, excess, plan time.

    python benchmarks/geometry.py [--no-cold] [--no-plan] [--rounds 2]

Three geometries side by side in one run:

* ``hull``: one convex hull per link (armopt before its convex decomposition; no exact check);
* ``pieces``: the convex pieces alone (links whose hull is > ``DECOMPOSE_EXCESS`` from the mesh
  decomposed by CoACD), no exact check;
* ``armopt``: the pieces, with every contact they find confirmed on the exact meshes (what
  ``CollisionChecker.in_collision`` and ``check_path`` do).

Printed:

1. False collision verdicts at the start and goal of every dev problem set (the bench README: every
   dev start and goal is collision-free on the exact meshes), by ``in_collision`` and by the
   validator's ``check_path`` of the resting configuration; Baxter's problems need both arms as one
   group and are skipped while ``load_problem`` cannot load them.
2. PR2's SRDF pose ``tuck_right_arm`` and Tiago at zero (example-robot-data), hull against armopt.
3. Load time of each robot: cold (an empty cache directory, so every link is built) and cached (a new
   process reading the cache; median of three), and every link whose hull exceeds the threshold
   with its pieces' excess (one-sided Hausdorff distance from the pieces to the mesh).
4. Panda dev plan time (70 problems, joint goals, one core, CPU time per plan): median per round with
   ``hull`` and with ``armopt``, alternating rounds in fresh processes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _common import BENCH, REPO, pin_to_one_core, problem_files

import armopt
from armopt.collision import robot_geometry as rg
from armopt.problem import problem_from_dict


def _erd_share() -> Path | None:
    try:
        import example_robot_data  # noqa: F401  (only to locate its share directory)
    except ImportError:
        pass
    share = (
        Path(sys.prefix) / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages" / "cmeel.prefix" / "share"
    )
    return share if (share / "example-robot-data").is_dir() else None


def robots() -> dict[str, dict]:
    """name -> from_urdf arguments, for the robots measured here (example-robot-data's when installed:
    ``pip install example-robot-data``)."""
    out = {}
    for name, urdf in (("panda", "panda"), ("ur5", "ur5"), ("fetch", "fetch"), ("baxter", "baxter")):
        d = BENCH / "robots" / f"{name}_mbm"
        out[name] = {"urdf_path": d / f"{urdf}.urdf", "srdf": d / f"{urdf}.srdf", "package_dirs": [d]}
    share = _erd_share()
    if share is not None:
        r = share / "example-robot-data" / "robots"
        out["pr2"] = {
            "urdf_path": r / "pr2_description/urdf/pr2.urdf",
            "srdf": r / "pr2_description/srdf/pr2.srdf",
            "package_dirs": [share],
            "base_link": "torso_lift_link",
            "tip_link": "r_wrist_roll_link",
        }
        out["tiago"] = {"urdf_path": r / "tiago_description/robots/tiago.urdf", "package_dirs": [share]}
        out["talos"] = {
            "urdf_path": r / "talos_data/robots/talos_reduced.urdf",
            "srdf": r / "talos_data/srdf/talos.srdf",
            "package_dirs": [share],
        }
    return out


def load(spec: dict, mode: str) -> armopt.Robot:
    """The robot with one of the three geometries (see the module docstring)."""
    old = rg.DECOMPOSE_EXCESS
    rg.DECOMPOSE_EXCESS = np.inf if mode == "hull" else old
    try:
        robot = armopt.Robot.from_urdf(**spec)
        rg.collision_bodies(robot)  # built here, with this mode's threshold
    finally:
        rg.DECOMPOSE_EXCESS = old
    if mode != "armopt":
        rg.use_bodies(robot, [replace(c, exact=None) for c in rg.collision_bodies(robot)])
    return robot


def verdicts(specs: dict) -> None:
    print("1. False collision verdicts at start and goal (every dev start and goal is free on the exact meshes)")
    print(f"   {'problems':12} {'n':>4} {'hull':>6} {'pieces':>7} {'armopt':>7} {'check_path':>11}")
    for name in ("panda", "ur5", "fetch", "baxter"):
        files = problem_files(BENCH / "mbm" / f"{name}_dev")
        row = {}
        try:
            for mode in ("hull", "pieces", "armopt"):
                robot = load(specs[name], mode)
                bad = path_bad = 0
                for f in files:
                    p = problem_from_dict(json.loads(f.read_text()), root=BENCH, source=f, robot=robot)
                    checker = armopt.CollisionChecker(robot, p.scene)
                    for q in (p.start, p.goal_joints):
                        bad += checker.in_collision(q)
                        if mode == "armopt":
                            path_bad += not checker.check_path(np.vstack([q, q])).collision_free
                row[mode] = bad
            row["path"] = path_bad
        except Exception as exc:  # noqa: BLE001  (a robot armopt cannot load yet is reported, not fatal)
            print(f"   {name + '_dev':12} skipped: {type(exc).__name__}: {str(exc)[:110]}")
            continue
        n = 2 * len(files)
        print(f"   {name + '_dev':12} {n:4d} {row['hull']:6d} {row['pieces']:7d} {row['armopt']:7d} {row['path']:11d}")


def named_poses(specs: dict) -> None:
    if "pr2" not in specs:
        print("2. PR2 / Tiago: example-robot-data not installed (pip install example-robot-data)")
        return
    print("2. Known poses (empty scene): link pairs in contact with one hull per link, and which of them")
    print("   the exact meshes confirm (Tiago ships no SRDF, so pairs MoveIt would disable are checked too)")
    for name, pose in (("pr2", "tuck_right_arm"), ("tiago", None)):
        hull, robot = load(specs[name], "hull"), load(specs[name], "armopt")
        q = robot.named_states[pose] if pose else np.clip(np.zeros(robot.n), robot.lower, robot.upper)
        hull_checker = armopt.CollisionChecker(hull, armopt.Scene())
        checker = armopt.CollisionChecker(robot, armopt.Scene())
        c = hull_checker.distances(q, 0.0)
        depth: dict[tuple, float] = {}
        for a, b, d in zip(c.link, c.other, c.distance):
            key = tuple(sorted((hull_checker.link_names[a], hull_checker.link_names[b])))
            depth[key] = min(depth.get(key, 0.0), float(d))
        confirmed = [k for k in depth if checker.exact_clearance(q, *k) <= 0.0]
        cleared = [f"{a}–{b} ({1e3 * depth[(a, b)]:.0f} mm)" for a, b in depth if (a, b) not in confirmed]
        print(
            f"   {name} {pose or 'zero'}: hull {len(depth)} pairs, exact {len(confirmed)}, in_collision {checker.in_collision(q)}; "
            f"cleared: {', '.join(cleared) or '-'}"
        )
        if confirmed:
            print(f"      confirmed: {', '.join(f'{a}–{b}' for a, b in confirmed)}")


def _load_seconds(spec: dict, cache: str) -> tuple[float, str]:
    code = (
        "import time, armopt, json, sys; from pathlib import Path; spec = json.loads(sys.argv[1]);"
        "spec = {k: (v if k in ('base_link', 'tip_link') else ([Path(x) for x in v] if isinstance(v, list) else Path(v))) for k, v in spec.items()};"
        "from armopt.collision import robot_geometry as rg;"
        "t = time.perf_counter(); r = armopt.Robot.from_urdf(**spec); b = rg.collision_bodies(r); dt = time.perf_counter() - t;"
        "print(dt, len(rg.link_geometry(r)), len(b), rg.stats['decompositions'])"
    )
    arg = json.dumps({k: ([str(x) for x in v] if isinstance(v, list) else str(v)) for k, v in spec.items()})
    env = {**os.environ, "ARMOPT_CACHE_DIR": cache}
    out = subprocess.run([sys.executable, "-c", code, arg], capture_output=True, text=True, env=env, check=True).stdout.split()
    return float(out[0]), f"{out[1]} links, {out[2]} bodies, {out[3]} decompositions"


def _geometry_only_seconds(spec: dict, cache: str) -> float:
    """Seconds to parse the URDF and read every link's geometry, in a new process (for a robot whose
    kinematic model does not load yet)."""
    code = (
        "import io, sys, time; from pathlib import Path; from types import SimpleNamespace; import yourdfpy;"
        "from armopt.collision import robot_geometry as rg; from armopt.robot_files import MeshResolver;"
        "u = Path(sys.argv[1]); t = time.perf_counter();"
        "urdf = yourdfpy.URDF.load(io.StringIO(u.read_text()), build_scene_graph=False, build_collision_scene_graph=False,"
        " load_meshes=False, load_collision_meshes=False);"
        "ns = SimpleNamespace(urdf=urdf.robot, mesh_resolver=MeshResolver(u.parent, tuple(map(Path, sys.argv[2:]))));"
        "[rg.build_link_geometry(ns, link) for link in urdf.robot.links];"
        "print(time.perf_counter() - t)"
    )
    env = {**os.environ, "ARMOPT_CACHE_DIR": cache}
    args = [str(spec["urdf_path"]), *map(str, spec.get("package_dirs", []))]
    return float(
        subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, check=True).stdout.split()[-1]
    )


def load_times(specs: dict, cold: bool) -> None:
    print(f"3. Load time (Robot.from_urdf in a new process) and the links whose hull exceeds {1e3 * rg.DECOMPOSE_EXCESS:.0f} mm")
    for name, spec in specs.items():
        try:
            with tempfile.TemporaryDirectory() as tmp:
                cache = tmp if cold else str(rg.cache_dir())
                first, what = _load_seconds(spec, cache)
                cached = float(np.median([_load_seconds(spec, cache)[0] for _ in range(3)]))
            robot = load(spec, "armopt")
        except Exception:  # noqa: BLE001  (as above): time its collision geometry alone
            seconds = [_geometry_only_seconds(spec, str(rg.cache_dir())) for _ in range(3)]
            print(f"   {name:7} Robot does not load yet; its link geometry alone, cached: {np.median(seconds):5.3f} s")
            continue
        built = sum(g.build_time for g in rg.link_geometry(robot))
        label = f"cold {first:6.2f} s" if cold else f"built in {built:6.1f} s (when cached)"
        print(f"   {name:7} {label}  cached {cached:5.3f} s  ({what})")
        for g in rg.link_geometry(robot):
            if g.hull_excess > rg.DECOMPOSE_EXCESS:
                print(
                    f"      {g.link:32} {len(g.pieces):2d} pieces, excess {1e3 * g.excess:5.1f} mm (one hull {1e3 * g.hull_excess:5.1f} mm)"
                )


def plan_worker(mode: str) -> None:
    pin_to_one_core()
    spec = robots()["panda"]
    robot = load(spec, mode)
    times = []
    for f in problem_files(BENCH / "mbm" / "panda_dev"):
        p = problem_from_dict(json.loads(f.read_text()), root=BENCH, source=f, robot=robot)
        checker = armopt.CollisionChecker(robot, p.scene)
        t0 = time.process_time()  # CPU time: on a shared machine, far steadier than wall time
        r = armopt.plan(robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), checker=checker)
        times.append((time.process_time() - t0, bool(r.success), r.diagnostics.iterations))
    print(json.dumps(times))


def plan_times(rounds: int) -> None:
    print("4. Panda dev plan CPU time (70 problems, joint goals, one core), alternating fresh processes")
    res: dict[str, list] = {"hull": [], "armopt": []}
    for _ in range(rounds):
        for mode in res:
            out = subprocess.run([sys.executable, __file__, "--plan-worker", mode], capture_output=True, text=True, check=True, cwd=REPO)
            res[mode].append(json.loads(out.stdout.strip().splitlines()[-1]))
    for mode, runs in res.items():
        med = [np.median([t for t, _, _ in r]) * 1e3 for r in runs]
        ok = [sum(s for _, s, _ in r) for r in runs]
        qps = np.median([q for _, _, q in runs[0]])
        print(
            f"   {mode:7} median per round {', '.join(f'{m:.0f}' for m in med)} ms (overall {np.median(med):.0f} ms), "
            f"successes {ok}, median QPs {qps:.0f}"
        )
    h, a = (np.median([np.median([t for t, _, _ in r]) for r in res[m]]) for m in ("hull", "armopt"))
    print(f"   armopt / hull: {a / h:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-cold", action="store_true", help="skip the cold loads (they decompose every concave link: minutes)")
    parser.add_argument("--no-plan", action="store_true", help="skip the Panda plan-time comparison")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--plan-worker", choices=["hull", "armopt"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.plan_worker:
        plan_worker(args.plan_worker)
        return
    specs = robots()
    print(f"armopt {armopt.__version__}: DECOMPOSE_EXCESS {1e3 * rg.DECOMPOSE_EXCESS:.0f} mm, cache {rg.cache_dir()}")
    verdicts(specs)
    named_poses(specs)
    load_times(specs, cold=not args.no_cold)
    if not args.no_plan:
        plan_times(args.rounds)


if __name__ == "__main__":
    main()

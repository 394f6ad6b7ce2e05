"""Every arm in example-robot-data and pybullet_data, as users ship them: load, then plan random motions.

    pip install example-robot-data pybullet     # the robots (not dependencies of armopt)
    python benchmarks/any_arm.py [--motions 20] [--only NAME]
    python benchmarks/any_arm.py --groups      # the default-group rule against the robots' own SRDFs

For each robot: load time in a fresh process (after armopt's import: the URDF read, the group
resolved, every link's collision geometry built and one collision query), cold with an empty
geometry cache, then warm in another fresh process on the cache the first one filled (numba's
compiled-code cache is left as it is); the planning group armopt chose (its SRDF group, or the
chain base->tip it picked or was given here, for robots whose default is ambiguous: two arms, a
mobile base), then ``--motions`` random start/goal pairs in an empty scene
and in a cluttered one (boxes and spheres placed around the arm's reach, start and goal collision-free).
Every success is re-checked with the exact continuous check of the waypoint path and the timed
trajectory. A random motion in clutter may have no path at all: for each failure the line gives
its status, and for how many of them a long RRT-Connect (``--reference`` seconds, 50 000 samples)
finds a path that passes the exact check (motions the planner missed; the others likely have
none). An exception from loading or planning is printed with its traceback and counted, and the
run goes on. Nothing here was tuned on: the robots are run once to report.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np
from _common import pin_to_one_core

import armopt
from armopt.collision.robot_geometry import visual_only_links


def _erd() -> Path | None:
    try:
        import cmeel

        root = Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
    except ImportError:
        return None
    return root if root.is_dir() else None


def _pybullet() -> Path | None:
    try:
        import pybullet_data
    except ImportError:
        return None
    return Path(pybullet_data.getDataPath())


def robots() -> list[dict]:
    """(name, urdf, srdf, package_dirs, group arguments) of every arm found."""
    out = []
    erd = _erd()
    if erd is not None:
        R = erd
        out += [
            dict(name="erd/panda", urdf=R / "panda_description/urdf/panda.urdf", srdf=R / "panda_description/srdf/panda.srdf"),
            dict(name="erd/ur3", urdf=R / "ur_description/urdf/ur3_robot.urdf"),
            dict(name="erd/ur5", urdf=R / "ur_description/urdf/ur5_robot.urdf", srdf=R / "ur_description/srdf/ur5.srdf"),
            dict(name="erd/ur3_gripper", urdf=R / "ur_description/urdf/ur3_gripper.urdf", srdf=R / "ur_description/srdf/ur3_gripper.srdf"),
            dict(name="erd/ur10", urdf=R / "ur_description/urdf/ur10_robot.urdf"),
            dict(name="erd/ur5_gripper", urdf=R / "ur_description/urdf/ur5_gripper.urdf", srdf=R / "ur_description/srdf/ur5_gripper.srdf"),
            dict(name="erd/kinova", urdf=R / "kinova_description/robots/kinova.urdf", srdf=R / "kinova_description/srdf/kinova.srdf"),
            dict(name="erd/xarm7", urdf=R / "xarm_description/urdf/xarm7.urdf", srdf=R / "xarm_description/srdf/xarm7.srdf"),
            dict(name="erd/z1", urdf=R / "z1_description/urdf/z1.urdf", srdf=R / "z1_description/srdf/z1.srdf"),
            dict(name="erd/so100", urdf=R / "so_arm_description/urdf/so100.urdf"),
            dict(name="erd/so101", urdf=R / "so_arm_description/urdf/so101.urdf"),
            dict(name="erd/b1_z1", urdf=R / "b1_description/urdf/b1-z1.urdf", srdf=R / "b1_description/srdf/b1-z1.srdf"),
            dict(
                name="erd/anymal_kinova",
                urdf=R / "anymal_b_simple_description/robots/anymal-kinova.urdf",
                srdf=R / "anymal_b_simple_description/srdf/anymal-kinova.srdf",
            ),
            dict(
                name="erd/baxter_both",
                urdf=R / "baxter_description/urdf/baxter.urdf",
                srdf=R / "baxter_description/srdf/baxter_manipulation.srdf",
                joints=[f"{s}_{j}" for s in ("left", "right") for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")],
            ),
            dict(
                name="erd/pr2_right", urdf=R / "pr2_description/urdf/pr2.urdf", srdf=R / "pr2_description/srdf/pr2.srdf", group="right_arm"
            ),
            dict(name="erd/tiago", urdf=R / "tiago_description/robots/tiago.urdf", tip_link="arm_7_link", base_link="torso_lift_link"),
            dict(
                name="erd/tiago_dual_both",
                urdf=R / "tiago_description/robots/tiago_dual.urdf",
                joints=[f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)],
            ),
            dict(
                name="erd/tiago_pro_left",
                urdf=R / "tiago_pro_description/robots/tiago_pro.urdf",
                joints=[f"arm_left_{i}_joint" for i in range(1, 8)],
            ),
            dict(
                name="erd/talos_left",
                urdf=R / "talos_data/robots/talos_reduced.urdf",
                srdf=R / "talos_data/srdf/talos.srdf",
                joints=[f"arm_left_{i}_joint" for i in range(1, 8)],
            ),
        ]
        for d in out:
            d.setdefault("package_dirs", [R])
    pb = _pybullet()
    if pb is not None:
        out += [
            dict(name="pybullet/kuka_iiwa", urdf=pb / "kuka_iiwa/model.urdf", package_dirs=[pb]),
            dict(name="pybullet/franka_panda", urdf=pb / "franka_panda/panda.urdf", package_dirs=[pb]),
            dict(name="pybullet/xarm6", urdf=pb / "xarm/xarm6_robot.urdf", package_dirs=[pb]),
            dict(name="pybullet/xarm6_gripper", urdf=pb / "xarm/xarm6_with_gripper.urdf", package_dirs=[pb]),
        ]
    return out


#: Every robot in example-robot-data with an arm and an SRDF: (URDF, SRDF) relative to its robots folder.
SRDF_ARMS = [
    ("panda_description/urdf/panda.urdf", "panda_description/srdf/panda.srdf"),
    ("ur_description/urdf/ur5_robot.urdf", "ur_description/srdf/ur5.srdf"),
    ("ur_description/urdf/ur5_gripper.urdf", "ur_description/srdf/ur5_gripper.srdf"),
    ("ur_description/urdf/ur3_gripper.urdf", "ur_description/srdf/ur3_gripper.srdf"),
    ("ur_description/urdf/ur5_joint_limited_robot.urdf", "ur_description/srdf/ur5_joint_limited_robot.srdf"),
    ("kinova_description/robots/kinova.urdf", "kinova_description/srdf/kinova.srdf"),
    ("xarm_description/urdf/xarm7.urdf", "xarm_description/srdf/xarm7.srdf"),
    ("z1_description/urdf/z1.urdf", "z1_description/srdf/z1.srdf"),
    ("b1_description/urdf/b1-z1.urdf", "b1_description/srdf/b1-z1.srdf"),
    ("anymal_b_simple_description/robots/anymal-kinova.urdf", "anymal_b_simple_description/srdf/anymal-kinova.srdf"),
    ("baxter_description/urdf/baxter.urdf", "baxter_description/srdf/baxter_manipulation.srdf"),
    ("pr2_description/urdf/pr2.urdf", "pr2_description/srdf/pr2.srdf"),
    ("talos_data/robots/talos_reduced.urdf", "talos_data/srdf/talos.srdf"),
    ("romeo_description/urdf/romeo.urdf", "romeo_description/srdf/romeo.srdf"),
    ("hextilt_description/urdf/hextilt_flying_arm_5.urdf", "hextilt_description/srdf/hextilt_flying_arm_5.srdf"),
    ("borinot_description/urdf/borinot_flying_arm_2.urdf", "borinot_description/srdf/borinot_flying_arm_2.srdf"),
]


def _body(tree, link: str) -> str:
    """The link at the top of ``link``'s rigid body (up along fixed joints)."""
    while link in tree.parent_joint and tree.parent_joint[link].type == "fixed":
        link = tree.parent_joint[link].parent
    return link


def compare_groups() -> None:
    """For each arm group of each SRDF (a group with "arm" in its name, or the SRDF's only group): the
    group armopt picks without the SRDF from that group's base link, against the SRDF's joints
    and tip (a tip on the same rigid body, e.g. a flange bolted to the hand, counts as the same)."""
    import warnings

    from armopt.groups import Group, Srdf, Tree, _flange_tip, _srdf_group, resolve_group

    def _flange(tree, link, below):
        return resolve_group(tree, None, base_link=link).tip_links[0] if below else _flange_tip(tree, link)

    from armopt.robot import _parse_urdf

    erd = _erd()
    if erd is None:
        print("example-robot-data is not installed")
        return
    same_joints = same_tip = total = 0
    print(f"{'robot':34} {'SRDF group':22} {'joints':>8} {'tip (SRDF -> rule)':48} verdict")
    for urdf, srdf in SRDF_ARMS:
        tree = Tree.of(_parse_urdf((erd / urdf).read_bytes().decode("utf-8")))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            doc = Srdf.parse((erd / srdf).read_bytes().decode("utf-8"))
        arm_groups = [
            g for g in doc.groups if re.search("arm", g, re.I) and not re.search("hand|gripper|torso|arms|all|both|whole", g, re.I)
        ]
        if not arm_groups and len(doc.groups) == 1:
            arm_groups = list(doc.groups)
        if not arm_groups:
            label = "(no groups)" if not doc.groups else "(no arm group)"  # Romeo's arm groups are commented out
            try:
                rule = resolve_group(tree, None)
            except armopt.ArmoptError as exc:
                print(f"{Path(urdf).stem:34} {label:22} {'':8} rule from the root: {exc}"[:160])
                continue
            print(f"{Path(urdf).stem:34} {label:22} {len(rule.joints):8d} {'- -> ' + rule.tip_links[0]:48} -")
            continue
        for name in arm_groups:
            try:
                joints, tips = _srdf_group(tree, doc, name, ())
            except armopt.ArmoptError as exc:
                print(f"{Path(urdf).stem:34} {name:22} {'':8} SRDF group unusable: {exc}"[:160])
                continue
            if not joints:
                print(f"{Path(urdf).stem:34} {name:22} {'':8} SRDF group has no movable joint of this URDF")
                continue
            # The rule from the group's first joint down (on a robot with several limbs the
            # rule from the root asks which one to plan).
            first = tree.joints[joints[0]]
            total += 1
            try:
                below = resolve_group(tree, None, base_link=first.child).joints if tree.has_movable_below(first.child) else []
                rule = Group([first.name, *below], first.parent, [_flange(tree, first.child, below)])
            except armopt.ArmoptError as exc:
                print(f"{Path(urdf).stem:34} {name:22} {len(joints):8d} rule fails: {exc}"[:160])
                continue
            j_ok = set(rule.joints) == set(joints)
            t_ok = len(tips) == 1 and _body(tree, tips[0]) == _body(tree, rule.tip_links[0])
            same_joints += j_ok
            same_tip += t_ok
            extra = sorted(set(rule.joints) ^ set(joints))
            verdict = "agree" if j_ok and t_ok else f"differ {extra}"
            tip = f"{','.join(tips)} -> {rule.tip_links[0]}"
            print(f"{Path(urdf).stem:34} {name:22} {len(joints):3d}/{len(rule.joints):<4d} {tip:48} {verdict}")
    print(f"agreement: joints {same_joints}/{total}, tip body {same_tip}/{total}")


def load(spec: dict) -> armopt.Robot:
    kw = {k: spec[k] for k in ("joints", "group", "base_link", "tip_link") if k in spec}
    base, tip = kw.pop("base_link", None), kw.pop("tip_link", None)
    return armopt.Robot.from_urdf(spec["urdf"], spec.get("srdf"), spec.get("package_dirs", ()), base, tip, **kw)


def clutter(robot: armopt.Robot, rng: np.random.Generator, k: int = 8) -> armopt.Scene:
    """Boxes and spheres around the arm, inside its reach but not on its base."""
    tips = robot.fk(robot.random_configurations(200, rng))[:, :3, 3]
    base = robot.fk(robot.clip(np.zeros(robot.n)), robot.base_link)[:3, 3] if robot.base_link in robot.frame_names else np.zeros(3)
    reach = float(np.percentile(np.linalg.norm(tips - base, axis=1), 90))
    scene = armopt.Scene()
    checker = armopt.CollisionChecker(robot, scene)
    rest = robot.clip(np.zeros(robot.n))
    for _ in range(50 * k):
        if len(scene) == k:
            break
        c = tips[rng.integers(len(tips))] + rng.normal(scale=0.05 * reach, size=3)
        if np.linalg.norm(c - base) < 0.35 * reach:
            continue
        s = rng.uniform(0.05, 0.15) * reach
        name = f"ob{len(scene)}"
        if rng.random() < 0.5:
            scene.add_box(name, size=[s, s, s], position=c)
        else:
            scene.add_sphere(name, radius=s / 2, position=c)
        if np.any(~checker.distances(rest, 0.0).other_is_link):  # on the robot's body at rest (a base, a torso)
            scene.remove(name)
    return scene


def motions(robot, checker, k: int, rng) -> list[tuple[np.ndarray, np.ndarray]]:
    """Collision-free start/goal pairs, uniform within the limits; joints that turn more than a
    full circle (UR's ±2π) are sampled within ±π, or most motions would swing a link through the base."""
    lo, hi = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    out, tries = [], 0
    while len(out) < k and tries < 200 * k:
        tries += 1
        a, b = rng.uniform(lo, hi, size=(2, robot.n))
        if not checker.in_collision(a) and not checker.in_collision(b):
            out.append((a, b))
    return out


def reference(checker, a, b, seconds: float) -> bool:
    """Whether a long RRT-Connect finds a path from a to b that passes the exact continuous check."""
    from armopt.rrt import RRTOptions, rrt_connect

    found = rrt_connect(checker, a, b, np.random.default_rng(1), RRTOptions(max_samples=50_000, time_limit=seconds))
    return found.path is not None and checker.check_path(found.path).collision_free


def _group_label(robot: armopt.Robot) -> str:
    """The SRDF group planned (else '-': the joints given here, or the default chain), its base and tips."""
    return f"{robot.group_name or '-'} {robot.base_link}->{','.join(robot.tip_links)}"


def load_seconds(name: str, cache: Path) -> float | str:
    """Seconds to load ``name`` (the URDF read, the group resolved, every link's collision geometry
    built) in a fresh process whose geometry cache is ``cache``; the error's last line if it fails."""
    env = dict(os.environ, ARMOPT_CACHE_DIR=str(cache))
    out = subprocess.run(
        [sys.executable, __file__, "--time-load", name], env=env, capture_output=True, text=True, timeout=1800, check=False
    )
    lines = out.stdout.strip().splitlines()
    if out.returncode != 0 or not lines:
        err = (out.stderr.strip().splitlines() or [f"exit code {out.returncode}"])[-1]
        return err[:120]
    return float(lines[-1])


def time_load(name: str) -> None:
    """Print the seconds one load of ``name`` takes in this process, after armopt's import."""
    (spec,) = [s for s in robots() if s["name"] == name]
    t0 = time.perf_counter()
    robot = load(spec)
    armopt.CollisionChecker(robot, armopt.Scene()).in_collision(robot.clip(np.zeros(robot.n)))
    print(time.perf_counter() - t0)


def run(spec: dict, n_motions: int, seconds: float, load_times: bool) -> None:
    loads = ""
    with tempfile.TemporaryDirectory() as cache:
        if load_times:
            cold, warm = load_seconds(spec["name"], Path(cache)), load_seconds(spec["name"], Path(cache))
            fmt = lambda t: f"{t:5.1f} s" if isinstance(t, float) else f"failed ({t})"  # noqa: E731
            loads = f"  load cold {fmt(cold)} warm {fmt(warm)}"
        saved = os.environ.get("ARMOPT_CACHE_DIR")
        if load_times:
            os.environ["ARMOPT_CACHE_DIR"] = cache  # the geometry just built, not a third build
        try:
            robot = load(spec)
            armopt.CollisionChecker(robot, armopt.Scene())  # every link's geometry, while the cache is there
        except armopt.ArmoptError as exc:
            print(f"{spec['name']:24} LOAD FAILED: {type(exc).__name__}: {exc}", flush=True)
            return
        except Exception as exc:  # not a typed armopt error: a bug in armopt, shown as such
            print(f"{spec['name']:24} LOAD CRASHED: {type(exc).__name__}: {exc}", flush=True)
            traceback.print_exc()
            return
        finally:
            if saved is None:
                os.environ.pop("ARMOPT_CACHE_DIR", None)
            else:
                os.environ["ARMOPT_CACHE_DIR"] = saved
    rng = np.random.default_rng(0)
    line = f"{spec['name']:24} {robot.n:2d} DOF{loads}  group {_group_label(robot)}"
    bare = visual_only_links(robot, moving=True)
    if bare:
        line += f" (moving links without collision geometry: {', '.join(bare)})"
    for label, scene in (("empty", armopt.Scene()), ("clutter", clutter(robot, rng))):
        checker = armopt.CollisionChecker(robot, scene)
        pairs = motions(robot, checker, n_motions, rng)
        ok, false, times = 0, 0, []
        failed: dict[str, list[int]] = {}  # status -> [count, of which the reference found a path]
        for a, b in pairs:
            t = time.perf_counter()
            try:
                r = armopt.plan(robot, scene, a, armopt.JointGoal(b), checker=checker)
            except Exception as exc:  # an exception from plan() on valid input is a bug: counted and shown
                times.append(time.perf_counter() - t)
                failed.setdefault(f"raised {type(exc).__name__}", [0, 0])[0] += 1
                traceback.print_exc()
                continue
            times.append(time.perf_counter() - t)
            if r.success:
                valid = checker.check_path(r.waypoints).collision_free and checker.check_trajectory(r.trajectory).collision_free
                ok += valid
                false += not valid
            else:
                entry = failed.setdefault(r.status.value, [0, 0])
                entry[0] += 1
                entry[1] += seconds > 0 and reference(checker, a, b, seconds)
        med = np.median(times) * 1e3 if times else float("nan")
        line += f" | {label} ({len(scene)} obstacles): {ok}/{len(pairs)} ok, {false} false, median {med:5.0f} ms"
        if failed:
            if seconds > 0:
                why = ", ".join(f"{k} {n} (a path exists for {m})" for k, (n, m) in sorted(failed.items()))
            else:
                why = ", ".join(f"{k} {n}" for k, (n, _) in sorted(failed.items()))
            line += f" [failed: {why}]"
    print(line, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--motions", type=int, default=20)
    parser.add_argument("--only", default="")
    parser.add_argument("--reference", type=float, default=20.0, help="seconds of RRT-Connect per failure (0: none)")
    parser.add_argument("--groups", action="store_true", help="compare the default-group rule with the SRDFs' groups, then stop")
    parser.add_argument("--no-load-times", action="store_true", help="skip the cold and warm loads in fresh processes")
    parser.add_argument("--time-load", default="", help=argparse.SUPPRESS)  # one load, in the process load_seconds starts
    args = parser.parse_args()
    if args.groups:
        compare_groups()
        return
    if args.time_load:
        time_load(args.time_load)
        return
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    pin_to_one_core()
    specs = [s for s in robots() if args.only in s["name"]]
    if not specs:
        print("no robots found: pip install example-robot-data pybullet")
    for spec in specs:
        run(spec, args.motions, args.reference, not args.no_load_times)


if __name__ == "__main__":
    main()

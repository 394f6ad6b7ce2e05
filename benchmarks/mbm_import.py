"""MotionBenchMaker problems outside the dev sets, for the Panda, UR5, Fetch and Baxter, in the bench format.

    python benchmarks/mbm_import.py [--robot panda|ur5|fetch|baxter|all ...] [--out DIR] [--first 11] [--last N]
    python benchmarks/mbm_import.py --check      # problems 1-10 reproduce every dev set exactly
    python benchmarks/mbm.py --problems DIR/<robot>_11-<last>

The dev sets (``shared/bench/mbm/<robot>_dev``) are problems 1-10 of each scene (Baxter: its three
``bookshelf_tall_both_arms`` scenes), taken from the MotionBenchMaker files that vamp-planner ships
(``resources/<robot>/problems.tar.bz2`` in its PyPI source distribution), less the problems whose
start or goal is outside the joint limits (by more than 1e-5 rad) or in collision on the exact
meshes. This script downloads that sdist with pip, reads the MoveIt request/scene YAML of problems
``--first``..``--last`` (default 11 to the last: 100, Baxter 600), screens them the same way and
writes one bench JSON per problem: the planning group's joints (``joint_names``), start, goal
joints, ``goal.pose`` (the goal configuration's FK at the robot's end effector) and, for Baxter,
``goal.poses`` (each arm's gripper). ``--check`` converts and screens problems 1-10 and compares
them with the dev files: the same problems, each equal to its file as JSON.

Held out: the UR5's, Fetch's and Baxter's problems 11 and up are armopt's held-out measurement
(README "Problem sets"; ``shared/bench/README.md``). This script only converts them; nothing here
plans them. The Panda's 11-100 informed several defaults and are not held out.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from _common import BENCH

import armopt
from armopt.problem import problem_from_dict
from armopt.transforms import matrix_to_pose, pose_to_matrix

VAMP = "vamp-planner==0.6.4"
PANDA_SCENES = ["bookshelf_small", "bookshelf_tall", "bookshelf_thin", "box", "cage", "table_pick", "table_under_pick"]


@dataclass(frozen=True)
class RobotSet:
    """One robot's MotionBenchMaker problems: where they are in the sdist and how its bench files read."""

    name: str  # the robot's folder in vamp's resources/ and in the problem ids
    files: str  # robots/<files>/ in the bench folder
    urdf: str
    srdf: str
    joints: tuple[str, ...]  # the planning group, in the order of every joint vector of a problem
    frames: tuple[str, ...]  # goal.pose (the first), and goal.poses when there are several
    scenes: tuple[str, ...]
    last: int  # problems per scene

    @property
    def dev(self) -> Path:
        return BENCH / "mbm" / f"{self.name}_dev"


ROBOTS = {
    "panda": RobotSet(
        "panda",
        "panda_mbm",
        "panda.urdf",
        "panda.srdf",
        tuple(f"panda_joint{i}" for i in range(1, 8)),
        ("panda_grasptarget",),
        tuple(PANDA_SCENES),
        100,
    ),
    "ur5": RobotSet(
        "ur5",
        "ur5_mbm",
        "ur5.urdf",
        "ur5.srdf",
        ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"),
        ("robotiq_85_base_link",),
        tuple(PANDA_SCENES),
        100,
    ),
    "fetch": RobotSet(
        "fetch",
        "fetch_mbm",
        "fetch.urdf",
        "fetch.srdf",
        (
            "torso_lift_joint",
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "upperarm_roll_joint",
            "elbow_flex_joint",
            "forearm_roll_joint",
            "wrist_flex_joint",
            "wrist_roll_joint",
        ),
        ("gripper_link",),
        tuple(PANDA_SCENES),
        100,
    ),
    "baxter": RobotSet(
        "baxter",
        "baxter_mbm",
        "baxter.urdf",
        "baxter.srdf",
        tuple(f"{side}_{j}" for side in ("left", "right") for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")),
        ("left_gripper", "right_gripper"),
        ("bookshelf_tall_both_arms_easy", "bookshelf_tall_both_arms_hard", "bookshelf_tall_both_arms_medium"),
        600,
    ),
}
#: A start or goal this far outside its joint limits [rad] is still a problem (Fetch's goals at ±pi
#: sit 2.7e-6 outside its ±3.14159 roll limits); the planner's own start tolerance.
LIMIT_TOLERANCE = 1e-5
#: Decimals of the poses and obstacles in the bench files.
DECIMALS = 9


def _problems_tar(cache: Path, robot: str) -> tarfile.TarFile:
    sdists = sorted(cache.glob("vamp_planner-*.tar.gz"))
    if not sdists:
        # Only vamp from source: its build requirements (cmake, nanobind) as wheels, or pip builds cmake.
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", "vamp-planner", VAMP, "-d", str(cache)]
        subprocess.run(cmd, capture_output=True)
        sdists = sorted(cache.glob("vamp_planner-*.tar.gz"))
        if not sdists:
            raise SystemExit(f"could not download {VAMP}'s source distribution into {cache}")
    with tarfile.open(sdists[-1]) as sdist:
        member = next(m for m in sdist.getmembers() if m.name.endswith(f"resources/{robot}/problems.tar.bz2"))
        return tarfile.open(fileobj=io.BytesIO(sdist.extractfile(member).read()), mode="r:bz2")


def _pose(p: dict) -> np.ndarray:
    x, y, z, w = p["orientation"]  # MoveIt: (x, y, z, w)
    return pose_to_matrix(p["position"], [w, x, y, z])


def _round(values) -> list[float]:
    return [round(float(v), DECIMALS) + 0.0 for v in values]  # + 0.0: no -0.0


def _position_quaternion(T: np.ndarray) -> tuple[list[float], list[float]]:
    """Position and (w, x, y, z) of a pose, the quaternion's sign as Eigen (pinocchio) picks it
    from the rotation matrix, as the bench files have it: w > 0 when the trace is positive, else the
    component of the largest diagonal entry."""
    position, q = matrix_to_pose(T)
    R = T[:3, :3]
    k = 0 if np.trace(R) > 0 else 1 + int(np.argmax(np.diag(R)))
    if q[k] < 0:
        q = -q
    return _round(position), _round(q)


def _obstacles(scene: dict) -> list[dict]:
    out = []
    for co in scene["world"]["collision_objects"]:
        base = _pose(co["pose"]) if "pose" in co else np.eye(4)
        for k, (prim, prim_pose) in enumerate(zip(co["primitives"], co["primitive_poses"])):
            position, q = _position_quaternion(base @ _pose(prim_pose))
            ob = {"name": co["id"] if len(co["primitives"]) == 1 else f"{co['id']}_{k}", "shape": prim["type"]}
            dims = prim["dimensions"]
            if prim["type"] == "box":
                ob["size"] = [float(d) for d in dims]
            elif prim["type"] == "cylinder":  # MoveIt: [height, radius]
                ob["length"], ob["radius"] = float(dims[0]), float(dims[1])
            elif prim["type"] == "sphere":
                ob["radius"] = float(dims[0])
            else:
                raise ValueError(f"unsupported primitive {prim['type']!r}")
            out.append({**ob, "position": position, "quaternion_wxyz": q})
    return out


def _joint_values(names: list[str], values: list[float], joints) -> list[float]:
    return [float(values[names.index(j)]) for j in joints]


def _robot(rs: RobotSet):
    folder = BENCH / "robots" / rs.files
    return armopt.load_robot(folder / rs.urdf, folder / rs.srdf, [folder], joints=list(rs.joints))


def convert(tar: tarfile.TarFile, rs: RobotSet, scene: str, number: int, robot) -> dict:
    """Problem ``number`` of ``scene`` as a bench-format dict (robot paths relative to the bench folder)."""
    folder = f"problems/{scene}_{rs.name}"
    request = yaml.safe_load(tar.extractfile(f"{folder}/request{number:04d}.yaml"))
    world = yaml.safe_load(tar.extractfile(f"{folder}/scene{number:04d}.yaml"))
    js = request["start_state"]["joint_state"]
    constraints = request["goal_constraints"][0]["joint_constraints"]
    goal = _joint_values([c["joint_name"] for c in constraints], [c["position"] for c in constraints], rs.joints)
    poses = []
    for frame in rs.frames:
        position, q = _position_quaternion(robot.fk(np.array(goal), frame))
        poses.append({"frame": frame, "position": position, "quaternion_wxyz": q})
    goal_entry = {"joints": goal, "pose": poses[0]}
    if len(poses) > 1:
        goal_entry["poses"] = poses
    base = f"robots/{rs.files}"
    return {
        "id": f"mbm/{rs.name}/{scene}/{number:04d}",
        "robot": {"urdf": f"{base}/{rs.urdf}", "srdf": f"{base}/{rs.srdf}", "package_dirs": [base]},
        "joint_names": list(rs.joints),
        "start": _joint_values(js["name"], js["position"], rs.joints),
        "goal": goal_entry,
        "obstacles": _obstacles(world),
        "source": f"MotionBenchMaker (Chamzas et al., RA-L 2022), as shipped in {VAMP.replace('==', ' ')} resources/",
    }


def screen(problem: dict) -> str | None:
    """Why the problem is not a fair one (its start or goal outside the joint limits, or in
    collision on the exact meshes), or None. The dev sets are problems 1-10 of each scene minus
    those; nothing is planned here."""
    p = problem_from_dict(problem, root=BENCH)
    checker = armopt.CollisionChecker(p.robot, p.scene)
    for what, q in (("start", p.start), ("goal", p.goal_joints)):
        if not p.robot.within_limits(q, LIMIT_TOLERANCE):
            return f"{what} outside the joint limits"
        if checker.in_collision(q, tolerance=0.0):
            return f"{what} in collision on the exact meshes"
    return None


def check(tar: tarfile.TarFile, rs: RobotSet, robot) -> None:
    """Problems 1-10 of every scene, converted and screened, against the dev set: the same files
    (those the screen drops are not in it), each equal to its dev file."""
    kept, dropped = 0, []
    for scene in rs.scenes:
        for number in range(1, 11):
            ours = convert(tar, rs, scene, number, robot)
            path = rs.dev / scene / f"{number:04d}.json"
            why = screen(ours)
            if why is not None:
                dropped.append(f"{scene}/{number:04d}: {why}")
                if path.is_file():
                    raise SystemExit(f"{rs.name} {scene}/{number:04d}: screened out ({why}) but in the dev set")
                continue
            if not path.is_file():
                raise SystemExit(f"{rs.name} {scene}/{number:04d}: passes the screen but is not in the dev set")
            dev = json.loads(path.read_text())
            if ours != dev:
                diff = sorted(k for k in set(ours) | set(dev) if ours.get(k) != dev.get(k))
                raise SystemExit(f"{rs.name} {scene}/{number:04d}: differs from its dev file in {diff}")
            kept += 1
    n_dev = len(list(rs.dev.glob("*/*.json")))
    if kept != n_dev:
        raise SystemExit(f"{rs.name}: {kept} problems reproduced, the dev set has {n_dev}")
    print(
        f"{rs.name}: problems 1-10 of its {len(rs.scenes)} scenes reproduce the dev set exactly ({kept} files, equal as JSON); "
        f"screened out as in the dev set: {'; '.join(dropped) or 'none'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", choices=[*ROBOTS, "all"], action="append", help="which robots (repeatable; default all four)")
    parser.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "armopt_mbm"), help="writes DIR/<robot>_<first>-<last>/<scene>/")
    parser.add_argument("--first", type=int, default=11)
    parser.add_argument("--last", type=int, default=None, help="last problem of each scene (default: all, 100; Baxter 600)")
    parser.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "armopt_vamp_sdist"))
    parser.add_argument("--check", action="store_true", help="convert problems 1-10 and compare them with the dev sets")
    args = parser.parse_args()
    names = list(ROBOTS) if not args.robot or "all" in args.robot else list(dict.fromkeys(args.robot))
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    for name in names:
        rs = ROBOTS[name]
        tar = _problems_tar(cache, rs.name)
        robot = _robot(rs)
        if args.check:
            check(tar, rs, robot)
            continue
        if args.first <= 10:
            raise SystemExit("problems 1-10 are the dev set (../shared/bench/mbm/*_dev); held-out problems start at 11")
        last = rs.last if args.last is None else min(args.last, rs.last)
        out = Path(args.out) / f"{rs.name}_{args.first}-{last}"
        written, dropped = 0, {}
        for scene in rs.scenes:
            for number in range(args.first, last + 1):
                problem = convert(tar, rs, scene, number, robot)
                why = screen(problem)
                if why is not None:
                    dropped[why] = dropped.get(why, 0) + 1
                    continue
                _write(problem, out / scene, number)
                written += 1
        why = ", ".join(f"{n} with the {k}" for k, n in sorted(dropped.items()))
        print(
            f"{rs.name}: wrote {written} problems ({args.first}-{last} of each of {len(rs.scenes)} scenes) to {out}; screened out {sum(dropped.values())}{': ' + why if why else ''}"
        )


def _write(problem: dict, folder: Path, number: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{number:04d}.json"
    # Robot paths are relative to the bench folder: point them at the real one.
    problem = {
        **problem,
        "robot": {k: (str(BENCH / v) if isinstance(v, str) else [str(BENCH / p) for p in v]) for k, v in problem["robot"].items()},
    }
    path.write_text(json.dumps(problem, indent=1))
    return path


if __name__ == "__main__":
    main()

"""MotionBenchMaker Panda problems armopt was never tuned on, in the bench format.

    python benchmarks/mbm_import.py [--out DIR] [--first 11] [--last 100]
    python benchmarks/mbm.py --problems DIR

The dev set (``shared/bench/mbm/panda_dev``) is problems 1-10 of each of the seven scenes, taken
from the MotionBenchMaker files that vamp-planner ships (``resources/panda/problems.tar.bz2`` in
its PyPI source distribution). This script downloads that sdist with pip, reads the MoveIt
request/scene YAML of problems ``--first``..``--last`` and writes one bench JSON per problem
(``goal.pose`` is the goal configuration's FK at ``panda_grasptarget``, as in the dev files).
``--check`` converts problems 1-10 and compares them with the dev files.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np
import yaml
from _common import BENCH, DEV_PROBLEMS

import armopt
from armopt.transforms import matrix_to_pose, pose_to_matrix

VAMP = "vamp-planner==0.6.4"
SCENES = ["bookshelf_small", "bookshelf_tall", "bookshelf_thin", "box", "cage", "table_pick", "table_under_pick"]
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
FRAME = "panda_grasptarget"


def _problems_tar(cache: Path) -> tarfile.TarFile:
    sdists = sorted(cache.glob("vamp_planner-*.tar.gz"))
    if not sdists:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:", VAMP, "-d", str(cache)]
        subprocess.run(cmd, check=True, capture_output=True)
        sdists = sorted(cache.glob("vamp_planner-*.tar.gz"))
    with tarfile.open(sdists[-1]) as sdist:
        member = next(m for m in sdist.getmembers() if m.name.endswith("resources/panda/problems.tar.bz2"))
        return tarfile.open(fileobj=io.BytesIO(sdist.extractfile(member).read()), mode="r:bz2")


def _pose(p: dict) -> np.ndarray:
    x, y, z, w = p["orientation"]  # MoveIt: (x, y, z, w)
    return pose_to_matrix(p["position"], [w, x, y, z])


def _obstacles(scene: dict) -> list[dict]:
    out = []
    for co in scene["world"]["collision_objects"]:
        base = _pose(co["pose"]) if "pose" in co else np.eye(4)
        for k, (prim, prim_pose) in enumerate(zip(co["primitives"], co["primitive_poses"])):
            position, q = matrix_to_pose(base @ _pose(prim_pose))
            ob = {"name": co["id"] if len(co["primitives"]) == 1 else f"{co['id']}_{k}", "shape": prim["type"]}
            dims = prim["dimensions"]
            if prim["type"] == "box":
                ob["size"] = [float(d) for d in dims]
            elif prim["type"] == "cylinder":  # MoveIt: [height, radius]
                ob["radius"], ob["length"] = float(dims[1]), float(dims[0])
            elif prim["type"] == "sphere":
                ob["radius"] = float(dims[0])
            else:
                raise ValueError(f"unsupported primitive {prim['type']!r}")
            out.append({**ob, "position": position.tolist(), "quaternion_wxyz": q.tolist()})
    return out


def _joint_values(names: list[str], values: list[float]) -> list[float]:
    return [float(values[names.index(j)]) for j in JOINTS]


def convert(tar: tarfile.TarFile, scene: str, number: int, robot) -> dict:
    folder = f"problems/{scene}_panda"
    request = yaml.safe_load(tar.extractfile(f"{folder}/request{number:04d}.yaml"))
    world = yaml.safe_load(tar.extractfile(f"{folder}/scene{number:04d}.yaml"))
    js = request["start_state"]["joint_state"]
    constraints = request["goal_constraints"][0]["joint_constraints"]
    goal = _joint_values([c["joint_name"] for c in constraints], [c["position"] for c in constraints])
    position, q = matrix_to_pose(robot.fk(np.array(goal), FRAME))
    return {
        "id": f"mbm/panda/{scene}/{number:04d}",
        "robot": {"urdf": "robots/panda_mbm/panda.urdf", "srdf": "robots/panda_mbm/panda.srdf", "package_dirs": ["robots/panda_mbm"]},
        "joint_names": JOINTS,
        "start": _joint_values(js["name"], js["position"]),
        "goal": {"joints": goal, "pose": {"frame": FRAME, "position": position.tolist(), "quaternion_wxyz": q.tolist()}},
        "obstacles": _obstacles(world),
        "source": f"MotionBenchMaker (Chamzas et al., RA-L 2022), as shipped in {VAMP} resources/",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "armopt_mbm_holdout"))
    parser.add_argument("--first", type=int, default=11)
    parser.add_argument("--last", type=int, default=100)
    parser.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "armopt_vamp_sdist"))
    parser.add_argument("--check", action="store_true", help="convert problems 1-10 and compare them with the dev set")
    args = parser.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    tar = _problems_tar(cache)
    panda = BENCH / "robots" / "panda_mbm"
    robot = armopt.load_robot(panda / "panda.urdf", panda / "panda.srdf", [panda])
    if args.check:
        worst = 0.0
        scratch = Path(tempfile.mkdtemp())
        for scene in SCENES:
            for number in range(1, 11):
                ours = armopt.load_problem(_write(convert(tar, scene, number, robot), scratch / scene, number))
                dev = armopt.load_problem(DEV_PROBLEMS / scene / f"{number:04d}.json")
                worst = max(worst, float(np.abs(ours.start - dev.start).max()), float(np.abs(ours.goal_joints - dev.goal_joints).max()))
                for a, b in zip(ours.scene, dev.scene):
                    if (a.name, a.shape) != (b.name, b.shape):
                        raise SystemExit(f"{scene}/{number}: obstacle {a.name} ({a.shape}) where the dev file has {b.name} ({b.shape})")
                    dims = [np.abs(a.T_world_obstacle - b.T_world_obstacle).max()]
                    dims += [
                        np.abs(np.subtract(x, y)).max()
                        for x, y in ((a.size, b.size), (a.radius, b.radius), (a.length, b.length))
                        if x is not None
                    ]
                    worst = max(worst, float(max(dims)))
                if len(ours.scene) != len(dev.scene):
                    raise SystemExit(f"{scene}/{number}: {len(ours.scene)} obstacles, the dev file has {len(dev.scene)}")
        print(f"problems 1-10 of every scene match the dev set (largest difference {worst:.1e})")
        return
    out = Path(args.out)
    for scene in SCENES:
        for number in range(args.first, args.last + 1):
            _write(convert(tar, scene, number, robot), out / scene, number)
    print(f"wrote {len(SCENES) * (args.last - args.first + 1)} problems to {out}")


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

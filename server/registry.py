"""Robots the service knows: the bundled ones and those registered over the API (kept on disk)."""

from __future__ import annotations

import base64
import binascii
import json
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import armopt
from armopt.assets import bundled_robots, robot_paths
from armopt.errors import ArmoptError, InvalidInputError, UnknownNameError

#: Total size of the files of one registered robot [bytes].
MAX_ROBOT_BYTES = 100 * 1024 * 1024


@dataclass(frozen=True)
class RobotSpec:
    """Enough to load a robot in any process: paths only."""

    id: str
    urdf: str
    srdf: str | None
    package_dirs: tuple[str, ...]
    base_link: str | None = None
    tip_link: str | None = None
    bundled: bool = False

    def load(self) -> armopt.Robot:
        return armopt.load_robot(self.urdf, self.srdf, self.package_dirs, self.base_link, self.tip_link)


class RobotRegistry:
    def __init__(self, data_dir: Path):
        self.root = data_dir / "robots"
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._specs: dict[str, RobotSpec] = {}
        for name in bundled_robots():
            urdf, srdf = robot_paths(name)
            self._specs[name] = RobotSpec(name, str(urdf), str(srdf) if srdf.is_file() else None, (str(urdf.parent),), bundled=True)
        for meta in sorted(self.root.glob("*/robot.json")):
            spec = RobotSpec(**json.loads(meta.read_text()))
            self._specs.setdefault(spec.id, spec)

    def get(self, robot_id: str) -> RobotSpec:
        with self._lock:
            spec = self._specs.get(robot_id)
            if spec is None:  # registered since (by another process sharing the data dir, e.g. the viewer's)
                spec = self._from_disk(robot_id)
            if spec is None:
                raise UnknownNameError("robot", robot_id, self._specs)
            return spec

    def _from_disk(self, robot_id: str) -> RobotSpec | None:
        meta = self.root / robot_id / "robot.json"
        if "/" in robot_id or robot_id.startswith(".") or not meta.is_file():
            return None
        spec = RobotSpec(**json.loads(meta.read_text()))
        self._specs[spec.id] = spec
        return spec

    def add(self, spec: RobotSpec) -> None:
        """Know a robot whose files already exist (no copy is made; not kept across restarts)."""
        with self._lock:
            self._specs[spec.id] = spec

    def ids(self) -> list[str]:
        with self._lock:
            return list(self._specs)

    def register(
        self, robot_id: str, urdf: str, srdf: str | None, files: dict[str, str], base_link=None, tip_link=None
    ) -> tuple[RobotSpec, armopt.Robot]:
        """Write the robot's files under ``robots/<id>/`` and load it; nothing is kept if it fails."""
        with self._lock:
            if robot_id in self._specs:
                raise InvalidInputError(f"a robot with id {robot_id!r} exists already; choose another id")
        folder = self.root / robot_id
        staging = self.root / f".{robot_id}.tmp"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        try:
            total = 0
            for rel, data in files.items():
                path = PurePosixPath(rel)
                if path.is_absolute() or ".." in path.parts or not path.parts:
                    raise InvalidInputError(f"file path {rel!r} must be relative and stay inside the robot's folder")
                try:
                    blob = base64.b64decode(data, validate=True)
                except (binascii.Error, ValueError) as exc:
                    raise InvalidInputError(f"file {rel!r} is not valid base64: {exc}") from exc
                total += len(blob)
                if total > MAX_ROBOT_BYTES:
                    raise InvalidInputError(f"robot files exceed {MAX_ROBOT_BYTES // (1024 * 1024)} MiB")
                target = staging.joinpath(*path.parts)
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(blob)
            (staging / "robot.urdf").write_text(urdf)
            if srdf is not None:
                (staging / "robot.srdf").write_text(srdf)
            spec = RobotSpec(
                robot_id, str(folder / "robot.urdf"), str(folder / "robot.srdf") if srdf else None, (str(folder),), base_link, tip_link
            )
            # Load from the staging folder first: a broken robot never reaches the registry.
            armopt.Robot.from_urdf(staging / "robot.urdf", staging / "robot.srdf" if srdf else None, [staging], base_link, tip_link)
            (staging / "robot.json").write_text(json.dumps(spec.__dict__))
            staging.rename(folder)
        except ArmoptError:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        except OSError as exc:
            shutil.rmtree(staging, ignore_errors=True)
            raise InvalidInputError(f"cannot store the robot's files: {exc}") from exc
        with self._lock:
            self._specs[robot_id] = spec
        return spec, spec.load()


def robot_info(spec: RobotSpec, robot: armopt.Robot) -> dict:
    return {
        "id": spec.id,
        "name": robot.name,
        "bundled": spec.bundled,
        "joint_names": robot.joint_names,
        "lower": robot.lower.tolist(),
        "upper": robot.upper.tolist(),
        "velocity_limits": robot.velocity_limits.tolist(),
        "acceleration_limits": robot.acceleration_limits.tolist(),
        "base_link": robot.base_link,
        "tip_link": robot.tip_link,
        "frames": robot.frame_names,
        "named_states": {k: v.tolist() for k, v in robot.named_states.items()},
    }

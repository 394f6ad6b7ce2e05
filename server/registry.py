"""Robots the service knows: the bundled ones and those registered over the API (kept on disk)."""

from __future__ import annotations

import base64
import binascii
import json
import shutil
import threading
import uuid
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
    """The bundled robots and those registered under ``<data_dir>/robots``; with ``shared`` (a store
    with ``put_robot``/``get_robot``/``robot_ids``, e.g. :class:`armopt_server.store_postgres.PostgresStore`),
    registered robots are also kept there, and robots registered by other instances are fetched
    from it (their files written under this data directory) when first asked for."""

    def __init__(self, data_dir: Path, shared=None):
        self.shared = shared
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
            if spec is None and self.shared is not None:  # registered by another instance sharing the store
                spec = self._from_shared(robot_id)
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

    def _from_shared(self, robot_id: str) -> RobotSpec | None:
        if "/" in robot_id or robot_id.startswith(".") or not robot_id:
            return None
        stored = self.shared.get_robot(robot_id)
        if stored is None:
            return None
        meta, files = stored
        folder = self.root / robot_id
        staging = self.root / f".{robot_id}.{uuid.uuid4().hex[:8]}.tmp"
        staging.mkdir(parents=True)
        for rel, blob in files.items():
            path = PurePosixPath(rel)
            if path.is_absolute() or ".." in path.parts or not path.parts:
                continue  # never written so by register(); not followed outside the folder
            target = staging.joinpath(*path.parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(blob)
        spec = _spec_in(folder, robot_id, meta)
        (staging / "robot.json").write_text(json.dumps(spec.__dict__))
        try:
            staging.rename(folder)
        except OSError:  # written meanwhile by another process on this data dir
            shutil.rmtree(staging, ignore_errors=True)
        self._specs[robot_id] = spec
        return spec

    def add(self, spec: RobotSpec) -> None:
        """Know a robot whose files already exist (no copy is made; not kept across restarts)."""
        with self._lock:
            self._specs[spec.id] = spec

    def ids(self) -> list[str]:
        with self._lock:
            ids = list(self._specs)
        if self.shared is not None:
            ids += [i for i in self.shared.robot_ids() if i not in set(ids)]
        return ids

    def register(
        self, robot_id: str, urdf: str, srdf: str | None, files: dict[str, str], base_link=None, tip_link=None
    ) -> tuple[RobotSpec, armopt.Robot]:
        """Write the robot's files under ``robots/<id>/`` and load it; nothing is kept if it fails."""
        with self._lock:
            if robot_id in self._specs or (self.shared is not None and robot_id in self.shared.robot_ids()):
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
            if self.shared is not None:
                meta = {"urdf": "robot.urdf", "srdf": "robot.srdf" if srdf else None, "base_link": base_link, "tip_link": tip_link}
                blobs = {
                    p.relative_to(staging).as_posix(): p.read_bytes() for p in staging.rglob("*") if p.is_file() and p.name != "robot.json"
                }
                if not self.shared.put_robot(robot_id, meta, blobs):
                    raise InvalidInputError(f"a robot with id {robot_id!r} exists already; choose another id")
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


def _spec_in(folder: Path, robot_id: str, meta: dict) -> RobotSpec:
    """The spec of a shared robot whose files are in ``folder`` (``meta``: paths relative to it)."""
    srdf = meta.get("srdf")
    return RobotSpec(
        robot_id,
        str(folder / meta["urdf"]),
        str(folder / srdf) if srdf else None,
        (str(folder),),
        meta.get("base_link"),
        meta.get("tip_link"),
    )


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

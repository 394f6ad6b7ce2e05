"""Robots the service knows: the bundled ones and those registered over the API (kept on disk)."""

from __future__ import annotations

import base64
import binascii
import functools
import json
import re
import shutil
import tempfile
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from armopt_server.limits import FILE_PATH_PATTERN, MAX_JOINTS, MAX_LINKS, MAX_ROBOT_BYTES, ROBOT_ID_PATTERN

import armopt
from armopt.assets import bundled_robots, robot_paths
from armopt.errors import ArmoptError, InvalidInputError, UnknownNameError
from armopt.groups import JointOrderError
from armopt.robot_files import referenced_files
from armopt.srdf import derive_disabled_pairs, write_srdf

_ID = re.compile(ROBOT_ID_PATTERN)
_FILE = re.compile(FILE_PATH_PATTERN)
_LINK = re.compile(r"<link[\s/>]")
_JOINT = re.compile(r"<joint[\s/>]")


class RobotExists(InvalidInputError):
    """A robot with this id is registered already (HTTP 409)."""


def check_robot_id(robot_id: str) -> str:
    """``robot_id`` if it matches :data:`ROBOT_ID_PATTERN` (so it is a safe folder name that can
    never be a staging folder, which starts with "."), else InvalidInputError."""
    if not isinstance(robot_id, str) or not _ID.fullmatch(robot_id):
        raise InvalidInputError(
            f"robot id must match {ROBOT_ID_PATTERN} (letters, digits, _ . -, not starting with . or -); got {robot_id!r}"
        )
    return robot_id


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

    def load(self, joints: list[str] | None = None, fixed_joints: dict[str, float] | None = None) -> armopt.Robot:
        """The robot, with its registered group or with ``joints`` as the group (``fixed_joints`` held)."""
        if joints is None and not fixed_joints:
            return armopt.load_robot(self.urdf, self.srdf, self.package_dirs, self.base_link, self.tip_link)
        if joints is None:
            joints = self.load().joint_names
        load = functools.partial(armopt.load_robot, self.urdf, self.srdf, self.package_dirs, fixed_joints=fixed_joints)
        try:
            return load(joints=list(joints))
        except JointOrderError as exc:  # the request's order is only the order of its vectors
            return load(joints=exc.tree_order)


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
        self._id_locks: dict[str, threading.Lock] = {}  # one registration of an id at a time
        self._specs: dict[str, RobotSpec] = {}
        for name in bundled_robots():
            urdf, srdf = robot_paths(name)
            self._specs[name] = RobotSpec(name, str(urdf), str(srdf) if srdf.is_file() else None, (str(urdf.parent),), bundled=True)
        for meta in sorted(self.root.glob("*/robot.json")):
            if _ID.fullmatch(meta.parent.name):  # (not a staging folder)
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
        if not isinstance(robot_id, str) or not _ID.fullmatch(robot_id):
            return None
        meta = self.root / robot_id / "robot.json"
        if not meta.is_file():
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
        self, robot_id: str, urdf: str, srdf: str | None, files: dict[str, str], base_link=None, tip_link=None, derive_srdf: bool = False
    ) -> tuple[RobotSpec, armopt.Robot]:
        """Write the robot's files under ``robots/<id>/`` and load it; nothing is kept if it fails.

        Atomic per id: the files go to a fresh staging folder (``.staging-*``, a name no id can
        have) that is renamed into place once the robot loads, under a lock of its own for the id,
        so concurrent registrations of one id give one robot and "exists already" for the others.
        """
        check_robot_id(robot_id)
        n_links, n_joints = len(_LINK.findall(urdf)), len(_JOINT.findall(urdf))
        if n_links > MAX_LINKS or n_joints > MAX_LINKS:
            raise InvalidInputError(f"the URDF has {n_links} links and {n_joints} joints; at most {MAX_LINKS} of each are allowed")
        with self._lock:
            id_lock = self._id_locks.setdefault(robot_id, threading.Lock())
        with id_lock:
            spec = self._register(robot_id, urdf, srdf, files, base_link, tip_link, derive_srdf)
        return spec, spec.load()

    def _register(self, robot_id, urdf, srdf, files, base_link, tip_link, derive_srdf=False) -> RobotSpec:
        folder = self.root / robot_id
        with self._lock:
            if robot_id in self._specs or folder.exists() or (self.shared is not None and robot_id in self.shared.robot_ids()):
                raise RobotExists(f"a robot with id {robot_id!r} exists already; choose another id")
        staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=self.root))
        try:
            total = 0
            for rel, data in files.items():
                path = PurePosixPath(rel)
                if not _FILE.fullmatch(rel) or path.is_absolute() or ".." in path.parts or not path.parts:
                    raise InvalidInputError(
                        f"file path {rel!r} must be relative, stay inside the robot's folder and match {FILE_PATH_PATTERN}"
                    )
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
            # Load from the staging folder first: a broken robot never reaches the registry.
            robot = armopt.Robot.from_urdf(staging / "robot.urdf", staging / "robot.srdf" if srdf else None, [staging], base_link, tip_link)
            if robot.n > MAX_JOINTS:
                raise InvalidInputError(f"the robot has {robot.n} movable joints; at most {MAX_JOINTS} are allowed")
            missing = referenced_files(staging / "robot.urdf", [staging]).missing  # visual meshes too: the viewer draws them
            if missing:
                raise InvalidInputError(
                    f"{len(missing)} mesh file(s) the URDF names were not uploaded: {missing[:5]}; send each under the "
                    "key the URDF names it by (armopt.client.Client.register_robot collects them)"
                )
            if srdf is None and derive_srdf:
                write_srdf(robot, derive_disabled_pairs(robot), staging / "robot.srdf")
                srdf = (staging / "robot.srdf").read_text()
            spec = RobotSpec(
                robot_id, str(folder / "robot.urdf"), str(folder / "robot.srdf") if srdf else None, (str(folder),), base_link, tip_link
            )
            (staging / "robot.json").write_text(json.dumps(spec.__dict__))
            if self.shared is not None:
                meta = {"urdf": "robot.urdf", "srdf": "robot.srdf" if srdf else None, "base_link": base_link, "tip_link": tip_link}
                blobs = {
                    p.relative_to(staging).as_posix(): p.read_bytes() for p in staging.rglob("*") if p.is_file() and p.name != "robot.json"
                }
                if not self.shared.put_robot(robot_id, meta, blobs):
                    raise RobotExists(f"a robot with id {robot_id!r} exists already; choose another id")
            staging.rename(folder)  # atomic; fails if the folder exists (then nothing is replaced)
        except UnknownNameError:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        except ArmoptError as exc:
            shutil.rmtree(staging, ignore_errors=True)
            message = str(exc).replace(str(staging), "<robot files>").replace(str(self.root), "<robots>")
            if message == str(exc):
                raise
            raise type(exc)(message) from None  # no server-internal path reaches the client
        except (OSError, ValueError, UnicodeError) as exc:
            shutil.rmtree(staging, ignore_errors=True)
            raise InvalidInputError(f"cannot store the robot's files: {exc}") from exc
        with self._lock:
            self._specs[robot_id] = spec
        return spec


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

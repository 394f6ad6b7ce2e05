"""Robots the service knows: the bundled ones and those registered over the API (kept on disk).

A registration is checked at once (the URDF and SRDF parse, the planning group resolves, every
mesh the URDF names was sent) and answered; the collision geometry (convex decomposition of each
link's meshes, minutes for a mesh-heavy robot) is then built in a process of its own, so neither
the event loop nor the solver pool waits for it. Until it is done the robot's ``geometry`` is
"building" (a plan waits for it within its time limit, other requests get a 409); then "ready",
and its files are in place under ``robots/<id>/``; or "failed" with the reason, and nothing is kept.
"""

from __future__ import annotations

import base64
import binascii
import functools
import json
import logging
import multiprocessing
import os
import re
import shutil
import socket
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from armopt_server import limits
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
_STAGING = ".staging-"
#: Age [s] after which another host's staging folder on a shared data dir counts as left behind.
_FOREIGN_STAGING_AGE = 24 * 3600.0
_JOINT = re.compile(r"<joint[\s/>]")


logger = logging.getLogger("armopt.server")


def _alive(pid: int) -> bool:
    """Whether a process with this id runs on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


class RobotExists(InvalidInputError):
    """A robot with this id is registered already (HTTP 409)."""


class RobotBuilding(ArmoptError):
    """The robot's collision geometry is still being built (HTTP 409): retry once ``GET
    /v1/robots/{id}`` says ``"geometry": "ready"``."""

    def __init__(self, robot_id: str, seconds: float):
        super().__init__(
            f"robot {robot_id!r} is still building its collision geometry ({seconds:.0f} s so far); "
            f"GET /v1/robots/{robot_id} says when it is ready (Client.register_robot(..., wait=True) waits for it)"
        )
        self.robot_id = robot_id


class RobotBuildFailed(InvalidInputError):
    """The robot's collision geometry could not be built; the id is free to register again (HTTP 422)."""


@dataclass
class Build:
    """The state of one robot's collision-geometry build."""

    status: str  # "building", "ready" or "failed"
    robot: armopt.Robot  # the robot without collision geometry (joints, limits, frames)
    spec: RobotSpec
    started: float = field(default_factory=time.monotonic)
    finished: float | None = None
    message: str | None = None

    def report(self) -> dict:
        out = {"geometry": self.status, "geometry_seconds": round((self.finished or time.monotonic()) - self.started, 2)}
        if self.message:
            out["geometry_error"] = self.message
        return out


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
        self._builds: dict[str, Build] = {}  # robots registered by this process: their geometry builds
        self._build_slot = threading.Semaphore(1)  # one build at a time (each uses a core fully)
        self._builder = _Builder()
        self._sweep_staging()
        for name in bundled_robots():
            urdf, srdf = robot_paths(name)
            self._specs[name] = RobotSpec(name, str(urdf), str(srdf) if srdf.is_file() else None, (str(urdf.parent),), bundled=True)
        for meta in sorted(self.root.glob("*/robot.json")):
            if _ID.fullmatch(meta.parent.name):  # (not a staging folder)
                spec = RobotSpec(**json.loads(meta.read_text()))
                self._specs.setdefault(spec.id, spec)

    def _staging(self) -> Path:
        """A fresh staging folder, named for this host and process (``.staging-<pid>@<host>@*``: no
        id starts with ".")."""
        return Path(tempfile.mkdtemp(prefix=f"{_STAGING}{os.getpid()}@{socket.gethostname()}@", dir=self.root))

    def _sweep_staging(self) -> None:
        """Remove the staging folders left by a service stopped or killed during a robot's build or
        fetch: on this host, those of processes that are gone or of this process's id (a restarted
        container's service has the same id; this registry has made none yet); those of another
        host (a data dir shared between containers or machines) once a day old."""
        host = socket.gethostname()
        for folder in self.root.glob(f"{_STAGING}*"):
            pid, at, rest = folder.name[len(_STAGING) :].partition("@")
            their_host = rest.partition("@")[0] if at else ""
            if their_host and their_host != host:
                try:
                    if time.time() - folder.stat().st_mtime < _FOREIGN_STAGING_AGE:
                        continue
                except OSError:
                    continue
            elif pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
                continue
            shutil.rmtree(folder, ignore_errors=True)
            logger.info("removed %s, left by a service that stopped during a robot's registration", folder.name)

    def close(self) -> None:
        """Stop the build process (a build in flight fails)."""
        self._builder.close()

    def get(self, robot_id: str) -> RobotSpec:
        """The robot's spec.

        Raises:
            RobotBuilding: its collision geometry is still being built.
            RobotBuildFailed: its build failed (the id is free again).
            UnknownNameError: no such robot.
        """
        with self._lock:
            build = self._builds.get(robot_id)
            if build is not None and build.status == "building":
                raise RobotBuilding(robot_id, time.monotonic() - build.started)
            spec = self._specs.get(robot_id)
            if spec is None and build is not None and build.status == "failed":
                raise RobotBuildFailed(
                    f"robot {robot_id!r} was not registered: building its collision geometry failed: {build.message}; "
                    "correct the robot and register it again"
                )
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
        staging = self._staging()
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

    def describe(self, robot_id: str, load) -> dict:
        """:func:`robot_info` with the geometry's state: ``geometry`` "building", "ready" or "failed"
        (then ``geometry_error`` says why), ``geometry_seconds`` the build's time so far.
        ``load(robot_id)`` gives the robot once it is ready."""
        with self._lock:
            build = self._builds.get(robot_id)
        if build is not None and build.status != "ready":
            return {**robot_info(build.spec, build.robot), **build.report()}
        spec = self.get(robot_id)
        return {**robot_info(spec, load(robot_id)), **(build.report() if build is not None else {"geometry": "ready"})}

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
        """Check the robot and start building its collision geometry; returns at once with the
        robot without collision geometry (its joints, limits and frames).

        The files go to a fresh staging folder (``.staging-*``, a name no id can have), renamed to
        ``robots/<id>/`` once the geometry is built; nothing is kept if a check or the build fails.
        Registrations of one id are serialized by a lock of their own and the id is reserved from
        the check on, so concurrent registrations of one id give one robot and "exists already"
        for the others.
        """
        check_robot_id(robot_id)
        n_links, n_joints = len(_LINK.findall(urdf)), len(_JOINT.findall(urdf))
        if n_links > MAX_LINKS or n_joints > MAX_LINKS:
            raise InvalidInputError(f"the URDF has {n_links} links and {n_joints} joints; at most {MAX_LINKS} of each are allowed")
        with self._lock:
            id_lock = self._id_locks.setdefault(robot_id, threading.Lock())
        with id_lock:
            spec, robot, staging = self._stage(robot_id, urdf, srdf, files, base_link, tip_link)
            with self._lock:
                self._specs[robot_id] = spec
                self._builds[robot_id] = Build("building", robot=robot, spec=spec)
        threading.Thread(
            target=self._build, args=(robot_id, staging, spec, srdf is None and derive_srdf), name=f"armopt-build-{robot_id}", daemon=True
        ).start()
        return spec, robot

    def _stage(self, robot_id, urdf, srdf, files, base_link, tip_link) -> tuple[RobotSpec, armopt.Robot, Path]:
        """Write the files to a staging folder and check the robot without building its geometry."""
        folder = self.root / robot_id
        with self._lock:
            if robot_id in self._specs or folder.exists() or (self.shared is not None and robot_id in self.shared.robot_ids()):
                raise RobotExists(f"a robot with id {robot_id!r} exists already; choose another id")
        staging = self._staging()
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
            # Everything but the collision geometry, from the staging folder: a broken robot never reaches the registry.
            robot = armopt.Robot(
                _without_collision(urdf),
                srdf_xml=srdf,
                urdf_dir=staging,
                package_dirs=(staging,),
                base_link=base_link,
                tip_link=tip_link,
                warn_self_collision=False,
            )
            if robot.n > MAX_JOINTS:
                raise InvalidInputError(f"the robot has {robot.n} movable joints; at most {MAX_JOINTS} are allowed")
            missing = referenced_files(staging / "robot.urdf", [staging]).missing  # visual meshes too: the viewer draws them
            if missing:
                raise InvalidInputError(
                    f"{len(missing)} mesh file(s) the URDF names were not uploaded: {missing[:5]}; send each under the "
                    "key the URDF names it by (armopt.client.Client.register_robot collects them)"
                )
        except UnknownNameError:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        except ArmoptError as exc:
            shutil.rmtree(staging, ignore_errors=True)
            message = self._scrub(str(exc), staging)
            if message == str(exc):
                raise
            raise type(exc)(message) from None  # no server-internal path reaches the client
        except (OSError, ValueError, UnicodeError) as exc:
            shutil.rmtree(staging, ignore_errors=True)
            raise InvalidInputError(f"cannot store the robot's files: {exc}") from exc
        spec = RobotSpec(
            robot_id,
            str(folder / "robot.urdf"),
            str(folder / "robot.srdf") if srdf is not None else None,
            (str(folder),),
            base_link,
            tip_link,
        )
        return spec, robot, staging

    def _scrub(self, message: str, staging: Path) -> str:
        return message.replace(str(staging), "<robot files>").replace(str(self.root), "<robots>")

    def _build(self, robot_id: str, staging: Path, spec: RobotSpec, derive_srdf: bool) -> None:
        """Build the geometry in a process of its own (it fills the shared geometry cache, from
        which every solver process then loads the robot), then move the files into place."""
        with self._build_slot:
            status, message = self._builder.build(staging, spec.base_link, spec.tip_link, derive_srdf)
        if status == "ready":
            try:
                self._commit(robot_id, staging, spec)
            except RobotExists as exc:
                status, message = "failed", str(exc)
            except (OSError, ArmoptError) as exc:
                status, message = "failed", f"cannot store the robot's files: {type(exc).__name__}: {exc}"
        with self._lock:
            build = self._builds[robot_id]
            build.finished = time.monotonic()
            if status == "ready":
                build.status, build.spec = "ready", self._specs[robot_id]
            else:
                shutil.rmtree(staging, ignore_errors=True)
                build.status, build.message = "failed", self._scrub(message or "the build failed without a message", staging)
                self._specs.pop(robot_id, None)
        log = logger.info if status == "ready" else logger.warning
        log(
            "robot %s: collision geometry %s after %.1f s%s",
            robot_id,
            status,
            build.finished - build.started,
            f": {build.message}" if build.message else "",
        )

    def _commit(self, robot_id: str, staging: Path, spec: RobotSpec) -> None:
        folder = self.root / robot_id
        srdf = staging / "robot.srdf"
        if srdf.is_file() and spec.srdf is None:  # derived by the build
            spec = RobotSpec(spec.id, spec.urdf, str(folder / "robot.srdf"), spec.package_dirs, spec.base_link, spec.tip_link)
        (staging / "robot.json").write_text(json.dumps(spec.__dict__))
        if self.shared is not None:
            meta = {
                "urdf": "robot.urdf",
                "srdf": "robot.srdf" if spec.srdf else None,
                "base_link": spec.base_link,
                "tip_link": spec.tip_link,
            }
            blobs = {
                p.relative_to(staging).as_posix(): p.read_bytes() for p in staging.rglob("*") if p.is_file() and p.name != "robot.json"
            }
            if not self.shared.put_robot(robot_id, meta, blobs):
                raise RobotExists(f"a robot with id {robot_id!r} was registered meanwhile by another instance; choose another id")
        staging.rename(folder)  # atomic; fails if the folder exists (then nothing is replaced)
        with self._lock:
            self._specs[robot_id] = spec


def _without_collision(urdf: str) -> str:
    """The URDF with its <collision> elements taken out: a robot that loads in milliseconds, with
    the same joints, limits and frames."""
    try:
        root = ET.fromstring(urdf.encode("utf-8"))
    except ET.ParseError:
        return urdf  # the robot's own loading reports it
    for link in root.iter("link"):
        for col in link.findall("collision"):
            link.remove(col)
    return ET.tostring(root, encoding="unicode")


class _Builder:
    """One process that builds robots' collision geometry, one robot at a time, kept for the next
    (a fresh process per build paid a spawn and an armopt import, 5–20 s under load). Spawned on
    the first build, not forked (the service has threads) nor from a fork server (which could
    outlive a stopped service by seconds): a daemon child of the service, ended with it. A build
    that kills it fails, and the next build starts another."""

    def __init__(self):
        self._proc = None
        self._conn = None

    def build(self, staging: Path, base_link, tip_link, derive_srdf: bool) -> tuple[str, str | None]:
        """("ready", None) once the robot in ``staging`` loads with its collision geometry (and its
        SRDF is derived, if asked), else ("failed", why). Called by one thread at a time. A process
        found dead before the request (killed while idle) is replaced and the request sent again;
        one still busy after :data:`~armopt_server.limits.GEOMETRY_BUILD_TIME_LIMIT` is ended."""
        request = (str(staging), base_link, tip_link, derive_srdf)
        for attempt in range(2):
            try:
                conn = self._connection()
                conn.send(request)
            except OSError as exc:  # dead before this build: start another, once
                self._lost()
                if attempt:
                    return "failed", f"cannot start the process building the collision geometry: {exc}"
                continue
            try:
                if not conn.poll(limits.GEOMETRY_BUILD_TIME_LIMIT):
                    if self._proc is not None:
                        self._proc.kill()  # at once: its build is what ran out of time
                    self._lost()
                    return "failed", (
                        f"building the collision geometry took longer than {limits.GEOMETRY_BUILD_TIME_LIMIT:g} s, the limit; "
                        "give simpler collision meshes (fewer triangles, or convex ones) and register the robot again"
                    )
                return conn.recv()
            except (EOFError, OSError):
                code = self._lost()
                return "failed", f"the process building the collision geometry died (exit code {code})"
        return "failed", "the process building the collision geometry could not be started"

    def _connection(self):
        if self._proc is None or not self._proc.is_alive():
            self._lost()
            ctx = multiprocessing.get_context("spawn")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_build_geometry, args=(os.getpid(), child), name="armopt-build", daemon=True)
            self._proc.start()
            child.close()
        return self._conn

    def _lost(self) -> int | None:
        """Forget the process (joined) and its pipe (closed); its exit code."""
        conn, self._conn = self._conn, None
        proc, self._proc = self._proc, None
        if conn is not None:
            conn.close()
        if proc is None:
            return None
        proc.join(timeout=1.0)  # an idle one returns at once: its pipe is closed
        if proc.exitcode is None:  # busy with a build
            proc.kill()
            proc.join()
        return proc.exitcode

    def close(self) -> None:
        """End the process: its pipe closed, it returns (one busy with a build is killed after 1 s)."""
        self._lost()


def _build_geometry(parent_pid: int, conn) -> None:
    """The build process: for each (folder, base_link, tip_link, derive_srdf) it receives, load the
    robot with its collision geometry (filling the disk cache) and answer ready or failed."""
    from armopt_server.worker import exit_with_parent

    exit_with_parent(parent_pid)
    while True:
        try:
            folder, base_link, tip_link, derive_srdf = conn.recv()
        except EOFError:  # the service closed its end
            return
        root = Path(folder)
        srdf = root / "robot.srdf"
        reply: tuple[str, str | None]
        try:
            robot: armopt.Robot | None = armopt.Robot.from_urdf(
                root / "robot.urdf", srdf if srdf.is_file() else None, [root], base_link, tip_link
            )
            if derive_srdf:
                write_srdf(robot, derive_disabled_pairs(robot), srdf)
            reply = ("ready", None)
        except ArmoptError as exc:
            reply = ("failed", f"{type(exc).__name__}: {exc}")
        except Exception as exc:  # a mesh library's own error: reported as the build's failure
            reply = ("failed", f"{type(exc).__name__} while building the collision geometry: {exc}")
        robot = None  # not kept between builds
        conn.send(reply)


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

"""Python client for the armopt REST API.

>>> from armopt.client import Client
>>> c = Client("http://127.0.0.1:8000")
>>> result = c.plan("iiwa14", start, armopt.JointGoal(goal), obstacles=scene.to_obstacles())
>>> result.success, result.trajectory.duration
"""

from __future__ import annotations

import base64
import dataclasses
import json as _json
import logging
import time
from pathlib import Path
from urllib.parse import urlencode

import numpy as np
import orjson
import urllib3

from armopt import schema
from armopt.attached import AttachedObject
from armopt.errors import ArmoptError, InvalidInputError
from armopt.ik import IKResult
from armopt.planner import JointGoal, PlanOptions, PlanResult, PoseGoal
from armopt.problem import GoalSpec
from armopt.robot import _srdf_text
from armopt.timing import TimedTrajectory

logger = logging.getLogger("armopt.client")


class ServerError(ArmoptError):
    """The server answered with an error; ``status_code`` and the server's ``message`` say why."""

    def __init__(self, status_code: int, message: str):
        super().__init__(f"HTTP {status_code}: {message}")
        self.status_code = status_code
        self.message = message


class BadRequestError(ServerError):
    """4xx other than 401/404: the request was malformed or described something impossible."""


class AuthenticationError(ServerError):
    """401: missing or wrong token."""


class NotFoundError(ServerError):
    """404: unknown robot, plan or route."""


class ConnectionFailed(ArmoptError):
    """The server could not be reached, or did not answer within the client's timeout."""


@dataclasses.dataclass
class RemotePlan(PlanResult):
    """A :class:`armopt.PlanResult` with the server's ``id`` and ``created`` time."""

    id: str = ""
    created: float = 0.0
    robot: str = ""


class Client:
    """Talks to an armopt server; safe to share between threads (connections are pooled and kept alive).

    Args:
        base_url: e.g. ``"http://127.0.0.1:8000"``.
        token: the server's ``ARMOPT_TOKEN``, if it has one.
        timeout: seconds to wait for one request (plans can take seconds).
    """

    def __init__(self, base_url: str = "http://127.0.0.1:8000", token: str | None = None, timeout: float = 120.0):
        self.base_url = str(base_url).rstrip("/")
        if not self.base_url.startswith(("http://", "https://")):
            raise ArmoptError(f"base_url must start with http:// or https://, like 'http://127.0.0.1:8000'; got {base_url!r}")
        headers = {"Content-Type": "application/json"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        # urllib3 rather than httpx: its request path is far shorter (httpcore and the pure-Python
        # h11 parser cost ~2 ms a request here once the process has slept through a plan).
        # A POST is never sent twice: only failures to connect are retried.
        self._timeout = timeout
        try:
            self._prefix = (urllib3.util.parse_url(self.base_url).path or "").rstrip("/")  # e.g. behind a proxy
            self._http = urllib3.connection_from_url(
                self.base_url,
                headers=headers,
                timeout=urllib3.Timeout(connect=min(timeout, 10.0), read=timeout),
                retries=urllib3.Retry(connect=2, read=0, redirect=0, status=0, other=0),
                maxsize=8,
                block=False,
            )
        except (urllib3.exceptions.HTTPError, ValueError) as exc:
            raise ArmoptError(f"base_url must be like 'http://127.0.0.1:8000'; got {base_url!r} ({exc})") from None

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------- transport
    def _request(self, method: str, path: str, json=None, params: dict | None = None, decode=None):
        """Send a request; the reply's JSON, or ``decode`` (a boundary type) validated from it."""
        body = None
        if json is not None:
            try:  # the standard encoder: orjson would send NaN as null, which an optional field takes as "default"
                body = _json.dumps(json, allow_nan=False, separators=(",", ":")).encode()
            except (TypeError, ValueError) as exc:
                raise InvalidInputError(
                    f"the request for {path} cannot be sent as JSON: {exc} (NaN and infinity are not allowed)"
                ) from None
        if params:
            path += "?" + urlencode(params)
        try:
            r = self._http.urlopen(method, self._prefix + path, body=body, redirect=False)
        except urllib3.exceptions.HTTPError as exc:
            reason = getattr(exc, "reason", exc)  # (a failure after the retries comes wrapped)
            if isinstance(reason, urllib3.exceptions.ReadTimeoutError):
                raise ConnectionFailed(
                    f"no answer from {self.base_url}{path} within {self._timeout:g} s; pass Client(timeout=...) for longer plans"
                ) from None
            raise ConnectionFailed(f"cannot reach {self.base_url}{path}: {reason}") from exc
        if r.status >= 400:
            text = r.data.decode(errors="replace")
            try:
                message = orjson.loads(r.data).get("detail", text)
            except (orjson.JSONDecodeError, AttributeError):
                message = text
            cls = {401: AuthenticationError, 404: NotFoundError}.get(r.status, BadRequestError if r.status < 500 else ServerError)
            raise cls(r.status, str(message))
        if decode is not None:
            return schema.load(decode, r.data)
        return orjson.loads(r.data)

    # ----------------------------------------------------------------- API
    def health(self) -> dict:
        return self._request("GET", "/v1/health")

    def robots(self) -> list[dict]:
        """Robots on the server: ``id``, ``joint_names``, ``lower``, ``upper``, limits, frames."""
        return self._request("GET", "/v1/robots")

    def robot(self, robot_id: str) -> dict:
        """One robot, with ``geometry``: "building" (after registration), "ready" or "failed"."""
        return self._request("GET", f"/v1/robots/{robot_id}")

    def wait_for_robot(self, robot_id: str, timeout: float | None = None, poll: float = 0.5) -> dict:
        """Wait until the robot's collision geometry is built, logging the progress (logger
        ``armopt.client``); returns :meth:`robot`.

        Raises:
            BadRequestError: the build failed (the message says why).
            ConnectionFailed: not ready within ``timeout`` s.
        """
        t0, said = time.monotonic(), 0.0
        while True:
            info = self.robot(robot_id)
            state = info.get("geometry", "ready")
            if state == "ready":
                logger.info("robot %s: collision geometry ready (%.1f s)", robot_id, info.get("geometry_seconds") or 0.0)
                return info
            if state == "failed":
                raise BadRequestError(422, f"robot {robot_id!r}: building its collision geometry failed: {info.get('geometry_error')}")
            waited = time.monotonic() - t0
            if timeout is not None and waited > timeout:
                raise ConnectionFailed(f"robot {robot_id!r} still building its collision geometry after {waited:.0f} s")
            if waited - said >= 5.0 or said == 0.0:
                logger.info("robot %s: building collision geometry (%.0f s)", robot_id, info.get("geometry_seconds") or waited)
                said = max(waited, 1e-9)
            time.sleep(poll)

    def register_robot(
        self,
        robot_id: str,
        urdf: str | Path,
        srdf: str | Path | None = None,
        package_dirs: str | Path | list[str | Path] | None = None,
        *,
        package_dir: str | Path | None = None,
        wait: bool = True,
        wait_timeout: float | None = None,
        **kw,
    ) -> dict:
        """Upload a URDF (and SRDF) with exactly the files it references.

        Args:
            robot_id: the id to register it under.
            urdf: the URDF file (in its ROS package tree, or anywhere with ``package_dirs``).
            srdf: the SRDF file (or its XML text).
            package_dirs: where its ``package://`` names are found, as for :meth:`armopt.Robot.from_urdf`.
            package_dir: one such folder (older spelling of ``package_dirs``).
            wait: wait until the server has built the robot's collision geometry (see
                :meth:`wait_for_robot`); False returns at once with ``"geometry": "building"``.
            wait_timeout: give up waiting after this many seconds (None: no limit).
            **kw: further registration fields (``base_link``, ``tip_link``).

        Raises:
            RobotModelError: the URDF or SRDF file cannot be read.
            InvalidInputError: a mesh the URDF names is not found here (nothing is sent).
            BadRequestError: the server refused the robot, saying why.
        """
        from armopt.robot_files import referenced_files

        dirs = package_dirs if package_dirs is not None else ([package_dir] if package_dir is not None else [])
        found = referenced_files(urdf, dirs)
        if found.missing:
            raise InvalidInputError(
                f"{len(found.missing)} mesh(es) the URDF names are not found here: {found.missing[:5]}; "
                "pass package_dirs= (the folders holding its packages)"
            )
        files = {key: base64.b64encode(path.read_bytes()).decode() for key, path in found.files.items()}
        # As for armopt.Robot.from_urdf: a path, or the SRDF's XML text itself.
        body = {"id": robot_id, "urdf": found.urdf, "srdf": _srdf_text(srdf or None), "files": files, **kw}
        info = self._request("POST", "/v1/robots", json=body)
        if wait and info.get("geometry", "ready") != "ready":
            return self.wait_for_robot(robot_id, wait_timeout)
        return info

    def plan(
        self,
        robot: str,
        start,
        goal: JointGoal | PoseGoal | list[PoseGoal] | dict,
        *,
        obstacles: list[dict] | None = None,
        joint_names: list[str] | None = None,
        fixed_joints: dict[str, float] | None = None,
        options: PlanOptions | dict | None = None,
        constraints: list | None = None,
        attached: list | None = None,
        allowed_contacts: list | None = None,
    ) -> RemotePlan:
        """Plan on the server; the result carries the server's ``id``.

        ``joint_names`` is the planning group (any subset of the robot's movable joints, in the
        order of ``start`` and the goal); ``fixed_joints`` holds the others; a list of PoseGoals
        places several frames at once; ``constraints`` are :class:`armopt.PoseConstraint` /
        :class:`armopt.LinearMotion` path constraints; ``attached`` :class:`armopt.AttachedObject`
        list, ``allowed_contacts`` pairs of links / objects that may touch."""
        body = {"robot": robot, "start": np.asarray(start, dtype=float).tolist(), "goal": _goal(goal), "obstacles": _data(obstacles or [])}
        if joint_names is not None:
            body["joint_names"] = list(joint_names)
        if fixed_joints is not None:
            body["fixed_joints"] = {str(k): float(v) for k, v in fixed_joints.items()}
        if options is not None:
            body["options"] = _data(options)
        if constraints:
            body["constraints"] = [_data(c) for c in constraints]
        if attached:
            body["attached"] = [_attached(a) for a in attached]
        if allowed_contacts:
            body["allowed_contacts"] = [list(p) for p in allowed_contacts]
        return self._request("POST", "/v1/plan", json=body, decode=RemotePlan)

    def plan_problem(self, problem: dict, robot: str, goal_kind: str = "joints", options: PlanOptions | dict | None = None) -> RemotePlan:
        """Send a bench-format problem dict with its robot swapped for the server's ``robot`` id."""
        body = {**problem, "robot": robot, "goal_kind": goal_kind}
        if options is not None:
            body["options"] = _data(options)
        return self._request("POST", "/v1/plan", json=body, decode=RemotePlan)

    def get_plan(self, plan_id: str) -> RemotePlan:
        return self._request("GET", f"/v1/plans/{plan_id}", decode=RemotePlan)

    def plans(self, limit: int = 20, offset: int = 0) -> dict:
        return self._request("GET", "/v1/plans", params={"limit": limit, "offset": offset})

    def ik(
        self, robot: str, position, quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), frame: str | None = None, method: str = "lm", **kw
    ) -> IKResult:
        target = PoseGoal(frame, position, quaternion_wxyz)
        body = {"robot": robot, "target": _data(target), "method": method, **{k: _data(v) for k, v in kw.items() if k != "attached"}}
        if kw.get("attached"):
            body["attached"] = [_attached(a) for a in kw["attached"]]
        return self._request("POST", "/v1/ik", json=body, decode=IKResult)

    def time_parameterize(
        self, waypoints, *, robot: str | None = None, vmax=None, amax=None, method: str = "spline", **kw
    ) -> TimedTrajectory:
        body = {"waypoints": np.asarray(waypoints, float).tolist(), "robot": robot, "method": method, **_data(kw)}
        if vmax is not None:
            body["vmax"] = np.asarray(vmax, float).tolist()
        if amax is not None:
            body["amax"] = np.asarray(amax, float).tolist()
        return schema.load(TimedTrajectory, self._request("POST", "/v1/timing", json=body)["trajectory"])

    def check(self, robot: str, *, q=None, path=None, obstacles: list[dict] | None = None, attached: list | None = None) -> dict:
        body = {"robot": robot, "obstacles": _data(obstacles or [])}
        if attached:
            body["attached"] = [_attached(a) for a in attached]
        if q is not None:
            body["q"] = np.asarray(q, float).tolist()
        if path is not None:
            body["path"] = np.asarray(path, float).tolist()
        return self._request("POST", "/v1/check", json=body)

    def viewer_state(self) -> dict:
        return self._request("GET", "/v1/viewer")

    def show(self, plan_id: str) -> dict:
        """Make the server's viewer show this plan."""
        return self._request("POST", f"/v1/viewer/show/{plan_id}")


def _goal(goal) -> dict:
    """The request's ``goal``: a :class:`GoalSpec` in its JSON form."""
    if isinstance(goal, dict):
        return goal
    if isinstance(goal, JointGoal):
        spec = GoalSpec(joints=goal.q, tolerance=goal.tolerance)
    elif isinstance(goal, PoseGoal):
        spec = GoalSpec(pose=goal)
    elif isinstance(goal, (list, tuple)) and goal and all(isinstance(g, PoseGoal) for g in goal):
        spec = GoalSpec(poses=list(goal))
    else:
        raise InvalidInputError(f"goal must be a JointGoal, a PoseGoal, a list of PoseGoals or a dict; got {type(goal).__name__}")
    return schema.dump(spec)


def _attached(a):
    """An :class:`armopt.AttachedObject` as it crosses the boundary: a mesh as its hull's vertices."""
    if isinstance(a, AttachedObject) and a.mesh is not None:
        import trimesh

        mesh = a.mesh if isinstance(a.mesh, trimesh.Trimesh) else trimesh.load(str(a.mesh), force="mesh")
        a = dataclasses.replace(a, mesh=None, vertices=np.asarray(mesh.convex_hull.vertices, float))
    return _data(a)


def _data(v):
    """Request data: a library boundary type in its one JSON form (:mod:`armopt.schema`), arrays as lists."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return schema.dump(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: _data(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_data(x) for x in v]
    return v

"""Request and reply models of the REST API, made of the library's own boundary types
(:mod:`armopt.schema`): ``options`` *is* :class:`armopt.PlanOptions` (partial input merged over its
defaults), a goal *is* :class:`armopt.problem.GoalSpec` with :class:`armopt.PoseGoal` poses, an
obstacle :class:`armopt.scene.ObstacleSpec`, a reply :class:`armopt.PlanResult`. Nothing here
copies a library field; what is added is the service's own: the robot id and the size limits
(:mod:`armopt_server.limits`)."""

from __future__ import annotations

import dataclasses
import typing
from typing import Annotated, Any

from armopt_server import limits as L
from pydantic import BaseModel, ConfigDict, Field, model_validator

import armopt
from armopt import schema
from armopt.attached import AttachedObject
from armopt.client import RemotePlan
from armopt.constraints import PathConstraint
from armopt.ik import IKOptions, IKResult
from armopt.problem import GoalSpec
from armopt.scene import ObstacleSpec
from armopt.schema import Coordinate, JointVector, Name
from armopt.timing import Payload, TimedTrajectory
from armopt.timing.spline import DEFAULT_SUBDIVISIONS

Rate = Annotated[float, Field(allow_inf_nan=False, ge=L.MIN_RATE, le=L.MAX_RATE)]
Fraction = Annotated[float, Field(allow_inf_nan=False, gt=0, le=1)]
RobotId = Annotated[str, Field(pattern=L.ROBOT_ID_PATTERN, description="a robot id (GET /v1/robots)")]
Vector = Annotated[list[Coordinate], Field(min_length=1, max_length=L.MAX_JOINTS)]
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)


Constraints = Annotated[
    list[PathConstraint],
    Field(max_length=L.MAX_CONSTRAINTS, description=f"path constraints (kind 'pose' or 'linear'), at most {L.MAX_CONSTRAINTS}"),
]
Attached = Annotated[list[AttachedObject], Field(max_length=L.MAX_ATTACHED, description=f"objects held by links, at most {L.MAX_ATTACHED}")]
AllowedContacts = Annotated[
    list[Annotated[list[Name], Field(min_length=2, max_length=2)]],
    Field(max_length=L.MAX_LINKS, description="pairs of links / attached objects that may touch"),
]
Obstacles = Annotated[list[ObstacleSpec], Field(max_length=L.MAX_OBSTACLES, description=f"at most {L.MAX_OBSTACLES} obstacles")]


def _check_obstacles(obstacles: list[ObstacleSpec] | None) -> None:
    total = sum(len(o.vertices) for o in obstacles or () if o.vertices is not None)
    if total > L.MAX_MESH_VERTICES:
        raise ValueError(f"the mesh obstacles have {total} vertices together; at most {L.MAX_MESH_VERTICES} are allowed")


def _check_rows(rows: list[list[float]] | None, name: str) -> None:
    if rows and any(len(r) != len(rows[0]) for r in rows):
        lengths = sorted({len(r) for r in rows})
        raise ValueError(f"every row of {name} must have the same length (one value per joint); got rows of lengths {lengths}")


_START, _GOAL = [-0.7, 0.6, 0.0, -1.5, 0.0, 1.0, 0.0], [0.7, 0.6, 0.0, -1.5, 0.0, 1.0, 0.0]
_CRATE = {
    "name": "crate",
    "shape": "box",
    "size": [0.2, 0.25, 0.3],
    "position": [0.6, 0.0, 0.33],
    "quaternion_wxyz": [0.9239, 0, 0, 0.3827],
}


def _example(example: dict) -> ConfigDict:
    """The strict config with a request example for the OpenAPI document (a working request on a
    bundled robot, which fuzzers such as Schemathesis start from)."""
    return ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [example]})


class PlanRequest(BaseModel):
    """A plan request in the bench problem format, with the robot given by id.

    The other keys of a bench file (``id``, ``source``, ``description``) are accepted and kept with the plan.
    """

    model_config = _example(
        {"robot": "iiwa14", "start": _START, "goal": {"joints": _GOAL}, "obstacles": [_CRATE], "options": {"time_limit": 5}}
    )
    robot: RobotId
    id: Annotated[str, Field(max_length=256)] | None = None
    source: Annotated[str, Field(max_length=4096)] | None = None
    description: Annotated[str, Field(max_length=4096)] | None = None
    joint_names: Annotated[list[Name], Field(max_length=L.MAX_JOINTS)] | None = Field(
        None, description="the planning group (any subset of the robot's movable joints) and the order of every vector"
    )
    fixed_joints: (
        Annotated[dict[Name, Annotated[float, Field(ge=-L.MAX_COORDINATE, le=L.MAX_COORDINATE)]], Field(max_length=L.MAX_JOINTS)] | None
    ) = Field(None, description="values of movable joints outside the group (default: 0 clamped into their limits)")
    start: JointVector
    goal: GoalSpec
    goal_kind: typing.Literal["joints", "pose"] | None = None
    obstacles: Obstacles = []
    constraints: Constraints = []
    attached: Attached = []
    allowed_contacts: AllowedContacts = []
    #: The library's PlanOptions; what the request leaves out keeps the library's defaults.
    options: Annotated[armopt.PlanOptions, schema.over_defaults(armopt.PlanOptions)] = Field(default_factory=armopt.PlanOptions)

    @model_validator(mode="after")
    def _sizes(self):
        _check_obstacles(self.obstacles)
        return self


class IKRequest(BaseModel):
    """Inverse kinematics: joint values that put ``target.frame`` (default: the tip) at the target pose."""

    model_config = _example({"robot": "iiwa14", "target": {"position": [0.5, 0.0, 0.5], "quaternion_wxyz": [0.0, 0.0, 1.0, 0.0]}})
    robot: RobotId
    target: armopt.PoseGoal
    method: armopt.ik.Method = armopt.ik.Method.LM
    q0: JointVector | None = None
    obstacles: Obstacles | None = None
    attached: Attached = []
    n_solutions: int = Field(1, ge=1, le=32)
    weights: Annotated[list[Annotated[float, Field(ge=0, le=1e6)]], Field(min_length=6, max_length=6)] | None = None
    options: Annotated[IKOptions, schema.over_defaults(IKOptions)] = Field(default_factory=IKOptions)

    @model_validator(mode="after")
    def _sizes(self):
        _check_obstacles(self.obstacles)
        return self


Path = Annotated[list[Vector], Field(min_length=1, max_length=L.MAX_PATH_WAYPOINTS)]


class TimingRequest(BaseModel):
    """Time a joint path: give ``robot`` (its limits, scaled; the spline and jerk-limited timings
    then also keep its position limits, stopping a joint on a waypoint at a limit it would pass)
    or ``vmax``/``amax`` directly."""

    model_config = _example({"waypoints": [_START, _GOAL], "robot": "iiwa14", "sample_period": 0.05})
    waypoints: Path
    robot: RobotId | None = None
    vmax: Annotated[list[Rate], Field(min_length=1, max_length=L.MAX_JOINTS)] | Rate | None = None
    amax: Annotated[list[Rate], Field(min_length=1, max_length=L.MAX_JOINTS)] | Rate | None = None
    method: typing.Literal["spline", "trapezoid", "jerk_limited", "torque_limited"] = "spline"
    jmax: Annotated[list[Rate], Field(min_length=1, max_length=L.MAX_JOINTS)] | Rate | None = Field(
        None, description="jerk limits for jerk_limited [rad/s³] (default: armopt.timing.default_jerk_limits)"
    )
    payload: Payload | None = None  # (torque_limited)
    subdivisions: int = Field(DEFAULT_SUBDIVISIONS, ge=1, le=16, description="spline pieces per segment")
    velocity_scaling: Fraction = 1.0
    acceleration_scaling: Fraction = 1.0
    sample_period: Annotated[float, Field(gt=0, le=1e3)] | None = Field(
        None, description=f"sample the trajectory every this many seconds [s]; at most {L.MAX_SAMPLES} samples"
    )

    @model_validator(mode="after")
    def _shape(self):
        _check_rows(self.waypoints, "waypoints")
        n = len(self.waypoints[0])
        for name in ("vmax", "amax"):
            v = getattr(self, name)
            if isinstance(v, list) and len(v) != n:
                raise ValueError(f"{name} has {len(v)} values but the waypoints have {n} joints")
        return self


class CheckRequest(BaseModel):
    """Check one configuration (``q``) or a joint-space path (``path``, exact continuous check)."""

    model_config = _example({"robot": "iiwa14", "obstacles": [_CRATE], "path": [_START, _GOAL]})
    robot: RobotId
    obstacles: Obstacles = []
    attached: Attached = []
    q: Vector | None = None
    path: Path | None = None
    max_distance: Annotated[float, Field(ge=0, le=10)] = 0.05

    @model_validator(mode="after")
    def _one(self):
        if (self.q is None) == (self.path is None):
            raise ValueError("give exactly one of 'q' (a configuration) or 'path' (a list of configurations)")
        _check_rows(self.path, "path")
        _check_obstacles(self.obstacles)
        return self


class RobotRegistration(BaseModel):
    """A robot to register: URDF (and SRDF) text plus every mesh file it names (collision and
    visual), base64-encoded, keyed as the URDF names them (``package://<pkg>/meshes/a.stl`` →
    ``<pkg>/meshes/a.stl``); ``armopt.client.Client.register_robot`` collects exactly those."""

    model_config = _STRICT
    id: RobotId
    urdf: str = Field(max_length=L.MAX_ROBOT_TEXT)
    srdf: str | None = Field(None, max_length=L.MAX_ROBOT_TEXT)
    files: dict[Annotated[str, Field(pattern=L.FILE_PATH_PATTERN)], str] = Field(default_factory=dict, max_length=L.MAX_ROBOT_FILES)
    base_link: Name | None = None
    tip_link: Name | None = None
    derive_srdf: bool = Field(
        False,
        description="without an SRDF: derive the disabled collision pairs by sampling (armopt.srdf) and keep them as the robot's SRDF",
    )


# ------------------------------------------------------------------------------ replies


class ErrorItem(BaseModel):
    loc: list[str]
    msg: str
    type: str


class ErrorReply(BaseModel):
    """Every error reply: ``detail`` says what was wrong (and what would be right); a 422 for an
    invalid request also lists each problem in ``errors``."""

    detail: str
    errors: list[ErrorItem] | None = None


_OPEN = ConfigDict(extra="allow")


class Health(BaseModel):
    status: typing.Literal["ok", "degraded"] = Field(description="'degraded' while a solver process is down (being replaced)")
    version: str
    workers: int = Field(description="solver processes the service runs")
    alive: int = Field(description="solver processes alive now")
    busy: int = Field(description="solver processes working on a request now")
    queued: int = Field(description="requests waiting for a solver process")
    replaced: int = Field(description="solver processes replaced since the start (crashed, killed or over time)")


class RobotInfo(BaseModel):
    model_config = _OPEN
    id: str
    name: str
    bundled: bool
    joint_names: list[str]
    lower: list[float]
    upper: list[float]
    velocity_limits: list[float]
    acceleration_limits: list[float]
    base_link: str
    tip_link: str
    frames: list[str]
    named_states: dict[str, list[float]]
    geometry: typing.Literal["building", "ready", "failed"] = Field("ready", description="the collision geometry: built after registration")
    geometry_error: str | None = Field(None, description="why the build failed (geometry 'failed')")
    geometry_seconds: float | None = Field(None, description="the build's time so far [s] (robots registered by this service)")


#: A plan as the service answers it: the library's PlanResult and the plan's id, time and robot
#: (the same type the client decodes).
PlanReply = RemotePlan


@dataclasses.dataclass
class StoredPlan(RemotePlan):
    """A stored plan with its request."""

    request: dict[str, Any] = dataclasses.field(default_factory=dict)


class PlanSummary(BaseModel):
    id: str
    created: float
    robot: str
    success: bool
    status: str
    duration: float | None = None
    plan_time: float | None = None


class PlanList(BaseModel):
    items: list[PlanSummary]
    total: int
    limit: int
    offset: int


@dataclasses.dataclass
class IKReply(IKResult):
    """The library's IKResult and the joints and frame it is for."""

    joint_names: list[str] = dataclasses.field(default_factory=list)
    frame: str = ""


class TimingSamples(BaseModel):
    """The trajectory sampled every ``sample_period``: times (k,) [s] and (k, n) joint values."""

    times: schema.Vector
    positions: schema.Matrix
    velocities: schema.Matrix
    accelerations: schema.Matrix
    jerks: schema.Matrix
    efforts: schema.Matrix | None = Field(None, description="inverse dynamics [N m] (torque_limited only)")


class TimingReply(BaseModel):
    """A timed path: the trajectory (piecewise cubic), its largest limit violation, and samples if asked."""

    method: str
    duration: float
    trajectory: TimedTrajectory
    max_violation: schema.Measured
    jmax: schema.Vector | float | None = Field(None, description="the jerk limits used (jerk_limited) [rad/s³]")
    samples: TimingSamples | None = None


class CheckReply(BaseModel):
    model_config = _OPEN
    within_limits: bool


class ViewerState(BaseModel):
    model_config = _OPEN
    port: int
    plan_id: str | None = None
    robot: str | None = None
    nodes: list[str]
    pid: int

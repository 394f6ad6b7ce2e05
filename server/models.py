"""Request and reply models. Options are generated from the library's own dataclasses (PlanOptions,
SQPParameters, IKOptions), so the API mirrors them field for field instead of a second schema; each
field gets its bounds from :data:`_BOUNDS` (limits in :mod:`armopt_server.limits`)."""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from typing import Annotated, Any

from armopt_server import limits as L
from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

import armopt
from armopt.ik import IKOptions
from armopt.timing.spline import DEFAULT_SUBDIVISIONS

FiniteFloat = Annotated[float, Field(allow_inf_nan=False, ge=-L.MAX_FLOAT, le=L.MAX_FLOAT)]
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-L.MAX_COORDINATE, le=L.MAX_COORDINATE)]
Positive = Annotated[float, Field(allow_inf_nan=False, gt=0, le=L.MAX_FLOAT)]
Length = Annotated[float, Field(allow_inf_nan=False, gt=0, le=L.MAX_COORDINATE)]
Rate = Annotated[float, Field(allow_inf_nan=False, ge=L.MIN_RATE, le=L.MAX_RATE)]
Fraction = Annotated[float, Field(allow_inf_nan=False, gt=0, le=1)]
Name = Annotated[str, Field(min_length=1, max_length=L.MAX_NAME)]
RobotId = Annotated[str, Field(pattern=L.ROBOT_ID_PATTERN, description="a robot id (GET /v1/robots)")]
Vector = Annotated[list[Coordinate], Field(min_length=1, max_length=L.MAX_JOINTS)]
Vec3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e3, le=1e3)]], Field(min_length=4, max_length=4)]
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
_MODELS: dict[type, type[BaseModel]] = {}

#: Bounds of the generated option models' fields: ``(class name, field) -> Field(...)``. Every int
#: and float field of PlanOptions, SQPParameters and IKOptions is listed (a test checks it).
_BOUNDS: dict[tuple[str, str], Any] = {
    ("PlanOptions", "n_waypoints"): Field(ge=3, le=L.MAX_PLAN_WAYPOINTS),
    ("PlanOptions", "d_safe"): Field(gt=0, le=1.0),
    ("PlanOptions", "d_check"): Field(gt=0, le=2.0),
    ("PlanOptions", "collision_coeff"): Field(gt=0, le=1e6),
    ("PlanOptions", "swept_substeps"): Field(ge=1, le=16),
    ("PlanOptions", "velocity_cost"): Field(ge=0, le=1e6),
    ("PlanOptions", "acceleration_cost"): Field(ge=0, le=1e6),
    ("PlanOptions", "max_initializations"): Field(ge=1, le=64),
    ("PlanOptions", "ik_solutions"): Field(ge=1, le=32),
    ("PlanOptions", "sampled_initialization"): Field(description="an RRT-Connect path as a last initialization"),
    ("PlanOptions", "velocity_scaling"): Field(gt=0, le=1),
    ("PlanOptions", "acceleration_scaling"): Field(gt=0, le=1),
    ("PlanOptions", "time_limit"): Field(ge=L.MIN_TIME_LIMIT, le=L.MAX_TIME_LIMIT, description="wall-clock budget of the plan [s]"),
    ("PlanOptions", "seed"): Field(ge=0, le=2**32 - 1),
    ("PlanOptions", "link_padding"): Field(max_length=L.MAX_LINKS, description="{link: padding [m]}, each in [0, 1]"),
    ("SQPParameters", "improve_ratio_threshold"): Field(ge=0, le=1),
    ("SQPParameters", "min_trust_box_size"): Field(gt=0, le=10),
    ("SQPParameters", "min_approx_improve"): Field(ge=0, le=L.MAX_FLOAT),
    ("SQPParameters", "min_approx_improve_frac"): Field(ge=-1, le=1),
    ("SQPParameters", "max_iterations"): Field(ge=1, le=1000),
    ("SQPParameters", "trust_shrink_ratio"): Field(gt=0, lt=1),
    ("SQPParameters", "trust_expand_ratio"): Field(ge=1, le=100),
    ("SQPParameters", "cnt_tolerance"): Field(gt=0, le=1),
    ("SQPParameters", "max_merit_coeff_increases"): Field(ge=0, le=20),
    ("SQPParameters", "merit_coeff_increase_ratio"): Field(gt=1, le=1000),
    ("SQPParameters", "min_violation_decrease"): Field(ge=-1, le=1),
    ("SQPParameters", "initial_trust_box_size"): Field(gt=0, le=100),
    ("SQPParameters", "initial_merit_error_coeff"): Field(gt=0, le=1e6),
    ("SQPParameters", "max_time"): Field(gt=0, le=L.MAX_TIME_LIMIT),
    ("SQPParameters", "qp_solver"): Field(max_length=L.MAX_NAME),
    ("IKOptions", "position_tolerance"): Field(gt=0, le=1),
    ("IKOptions", "orientation_tolerance"): Field(gt=0, le=math.pi),
    ("IKOptions", "max_iterations"): Field(ge=1, le=10_000),
    ("IKOptions", "max_attempts"): Field(ge=1, le=1000),
    ("IKOptions", "lm_damping"): Field(gt=0, le=1e6),
    ("IKOptions", "max_step"): Field(gt=0, le=10),
    ("IKOptions", "distinct"): Field(ge=0, le=10),
    ("PlanOptions", "jerk_limits"): Field(ge=L.MIN_RATE, le=L.MAX_RATE, description="[rad/s³], one or one per joint"),
    ("PlanOptions", "payload"): Field(description="a load the arm carries, for torque_limited timing"),
    ("Payload", "mass"): Field(ge=0, le=1e4, description="[kg]"),
    ("Payload", "com"): Field(ge=-10, le=10, description="centre of mass in the frame [m]"),
    ("Payload", "inertia"): Field(ge=-1e4, le=1e4, description="about the centre of mass [kg m²]"),
}


def model_of(cls: type) -> type[BaseModel]:
    """A pydantic model with the fields, types and defaults of dataclass ``cls`` (recursively),
    each field bounded as :data:`_BOUNDS` says.

    Non-finite float defaults (JSON cannot carry them) become ``None``, meaning "the library default".
    """
    if cls in _MODELS:
        return _MODELS[cls]
    hints = typing.get_type_hints(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        tp = _convert(hints[f.name])
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = ...
        if dataclasses.is_dataclass(default):
            sub = model_of(type(default))
            fields[f.name] = (sub, Field(default_factory=lambda s=sub, d=default: s(**_model_kwargs(d))))
            continue
        if isinstance(default, float) and not math.isfinite(default):
            tp, default = tp | None, None
        bound = _BOUNDS.get((cls.__name__, f.name))
        if bound is not None:
            tp = _bounded(tp, bound)
        fields[f.name] = (tp, default)
    model = create_model(f"{cls.__name__}Model", __config__=_STRICT, __doc__=cls.__doc__, **fields)
    # A module attribute of its own name: pickle finds classes by name, and requests are pickled
    # to the solver processes (a nested model without one fails there).
    model.__module__ = __name__
    globals()[model.__name__] = model
    _MODELS[cls] = model
    return model


def _bounded(tp, bound):
    """``tp`` (or each non-None member of a union) annotated with the constraints of ``bound``."""
    args = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
    out = []
    for a in args:
        if a is type(None):
            out.append(a)
            continue
        base = typing.get_args(a)[0] if typing.get_origin(a) is Annotated else a
        if typing.get_origin(base) is tuple:  # the bound is each element's (a tuple of tuples: each one's)
            inner = typing.get_args(base)
            if len(inner) == 2 and inner[1] is Ellipsis:
                out.append(Annotated[tuple[_bounded(inner[0], bound), ...], Field(max_length=L.MAX_JOINTS)])
            else:
                out.append(tuple[tuple(_bounded(t, bound) for t in inner)])
            continue
        if dataclasses.is_dataclass(base) or (isinstance(base, type) and issubclass(base, BaseModel)) or not _numeric(bound):
            out.append(base if not _numeric(bound) else Annotated[base, bound])
            continue
        out.append(Annotated[base, bound] if base is not float else Annotated[float, Field(allow_inf_nan=False), bound])
    return out[0] if len(out) == 1 else typing.Union[tuple(out)]  # noqa: UP007


def _numeric(bound) -> bool:
    """Whether ``bound`` constrains a value (ge/le/gt/lt/length), or only describes it."""
    return any(type(m).__name__ in ("Ge", "Le", "Gt", "Lt", "MinLen", "MaxLen") for m in bound.metadata)


def _model_kwargs(d) -> dict:
    out = {}
    for f in dataclasses.fields(d):
        v = getattr(d, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[f.name] = model_of(type(v))(**_model_kwargs(v)) if dataclasses.is_dataclass(v) else v
    return out


def _convert(tp):
    if tp is float:
        return FiniteFloat
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return typing.Union[tuple(_convert(a) for a in typing.get_args(tp))]  # noqa: UP007
    if dataclasses.is_dataclass(tp):
        return model_of(tp)
    return tp


@functools.cache
def _type_hints(cls: type) -> dict:
    return typing.get_type_hints(cls)  # resolves string annotations: ~0.1 ms a class, so once


def to_dataclass(cls: type, model: BaseModel | None):
    """The dataclass ``cls`` from its generated model (``None`` fields keep the library default)."""
    if model is None:
        return cls()
    kwargs = {}
    hints = _type_hints(cls)
    for f in dataclasses.fields(cls):
        v = getattr(model, f.name)
        if v is None and f.default is not None and f.default is not dataclasses.MISSING:
            continue
        tp = hints[f.name]
        if isinstance(v, BaseModel):
            sub = tp if dataclasses.is_dataclass(tp) else next(a for a in typing.get_args(tp) if dataclasses.is_dataclass(a))
            v = to_dataclass(sub, v)
        kwargs[f.name] = v
    return cls(**kwargs)


PlanOptionsModel = model_of(armopt.PlanOptions)
PayloadModel = model_of(armopt.Payload)
IKOptionsModel = model_of(IKOptions)


#: Per-axis tolerances: three numbers, ``null`` freeing an axis (JSON has no inf).
AxisTolerances = Annotated[list[Annotated[float, Field(gt=0, le=1e3)] | None], Field(min_length=3, max_length=3)]
_FREE = [None, None, None]


def axis_tolerances(v):
    """A scalar tolerance as is; per-axis ones with ``None`` (free) as inf, as the library takes them."""
    return v if not isinstance(v, list) else tuple(math.inf if x is None else float(x) for x in v)


class PoseModel(BaseModel):
    """A pose goal; a tolerance is a bound on the error's norm, or per axis of the goal frame (``null`` frees one)."""

    model_config = _STRICT
    frame: Name | None = None
    position: Vec3
    quaternion_wxyz: Vec4 = [1.0, 0.0, 0.0, 0.0]
    position_tolerance: Annotated[float, Field(gt=0, le=1)] | AxisTolerances = 0.005
    orientation_tolerance: Annotated[float, Field(gt=0, le=math.pi)] | AxisTolerances = 0.05

    def to_goal(self) -> armopt.PoseGoal:
        return armopt.PoseGoal(
            self.frame,
            self.position,
            self.quaternion_wxyz,
            axis_tolerances(self.position_tolerance),
            axis_tolerances(self.orientation_tolerance),
        )


class PoseConstraintModel(BaseModel):
    """``armopt.PoseConstraint``: the frame within per-axis tolerances of a target all along the motion."""

    model_config = _STRICT
    kind: typing.Literal["pose"] = "pose"
    frame: Name | None = None
    position: Vec3 | None = None
    quaternion_wxyz: Vec4 | None = None
    position_tolerance: AxisTolerances = _FREE
    orientation_tolerance: AxisTolerances = _FREE

    def to_library(self):
        return armopt.PoseConstraint(
            self.frame,
            self.position,
            self.quaternion_wxyz,
            axis_tolerances(self.position_tolerance),
            axis_tolerances(self.orientation_tolerance),
        )


class LinearMotionModel(BaseModel):
    """``armopt.LinearMotion``: the frame on the straight line from its start pose to the goal pose."""

    model_config = _STRICT
    kind: typing.Literal["linear"]
    frame: Name | None = None
    tolerance: Annotated[float, Field(gt=0, le=1)] = 0.001
    orientation_tolerance: Annotated[float, Field(gt=0, le=math.pi)] = 0.01
    spacing: Annotated[float, Field(ge=1e-3, le=10)] = 0.01

    def to_library(self):
        return armopt.LinearMotion(self.frame, self.tolerance, self.orientation_tolerance, self.spacing)


Constraints = Annotated[
    list[Annotated[PoseConstraintModel | LinearMotionModel, Field(discriminator="kind")]],
    Field(max_length=L.MAX_CONSTRAINTS, description=f"path constraints (kind 'pose' or 'linear'), at most {L.MAX_CONSTRAINTS}"),
]


class GoalModel(BaseModel):
    """A joint goal (``joints``) or a pose goal (``pose``); a bench file's goal has both, and then
    ``goal_kind`` on the request (default ``"joints"``) picks one."""

    model_config = _STRICT
    joints: Vector | None = None
    pose: PoseModel | None = None
    poses: Annotated[list[PoseModel], Field(min_length=1, max_length=L.MAX_GOAL_FRAMES)] | None = Field(
        None, description="one pose per end effector (two-armed groups); the first is also 'pose'"
    )
    tolerance: Annotated[float, Field(gt=0, le=1)] = 1e-3

    @model_validator(mode="after")
    def _one(self):
        if self.joints is None and self.pose is None and not self.poses:
            raise ValueError("goal needs 'joints' (a joint vector), 'pose' ({frame, position, quaternion_wxyz}) or 'poses'")
        return self


Face = Annotated[list[Annotated[int, Field(ge=0, lt=L.MAX_MESH_VERTICES)]], Field(min_length=3, max_length=3)]


class ObstacleModel(BaseModel):
    """One obstacle in the bench format: ``shape`` and its dimensions (box: ``size``; sphere:
    ``radius``; cylinder, capsule: ``radius`` and ``length``; mesh: ``vertices``, its convex hull
    is used), at ``position`` with orientation ``quaternion_wxyz`` [m]."""

    model_config = _STRICT
    name: Name | None = None
    shape: typing.Literal["box", "sphere", "cylinder", "capsule", "mesh"]
    size: Annotated[list[Length], Field(min_length=3, max_length=3)] | None = None
    radius: Length | None = None
    length: Length | None = None
    vertices: Annotated[list[Vec3], Field(min_length=4, max_length=L.MAX_MESH_VERTICES)] | None = None
    faces: Annotated[list[Face], Field(max_length=2 * L.MAX_MESH_VERTICES)] | None = None
    position: Vec3 = [0.0, 0.0, 0.0]
    quaternion_wxyz: Vec4 = [1.0, 0.0, 0.0, 0.0]
    padding: Annotated[float, Field(ge=0, le=1)] = Field(0.0, description="margin the robot keeps from it beyond d_safe [m]")


class AttachedModel(BaseModel):
    """``armopt.AttachedObject``: an object moving with ``link`` (an obstacle's shape keywords, its
    pose in the link's frame), colliding with the scene and the robot except ``touch_links``."""

    model_config = _STRICT
    name: Name
    link: Name
    shape: typing.Literal["box", "sphere", "cylinder", "capsule", "mesh"]
    size: Annotated[list[Length], Field(min_length=3, max_length=3)] | None = None
    radius: Length | None = None
    length: Length | None = None
    vertices: Annotated[list[Vec3], Field(min_length=4, max_length=L.MAX_MESH_VERTICES)] | None = None
    position: Vec3 = [0.0, 0.0, 0.0]
    quaternion_wxyz: Vec4 = [1.0, 0.0, 0.0, 0.0]
    touch_links: Annotated[list[Name], Field(max_length=L.MAX_LINKS)] = []

    def to_library(self) -> armopt.AttachedObject:
        d = self.model_dump(exclude_none=True)
        d["touch_links"] = tuple(d["touch_links"])
        return armopt.AttachedObject(**d)


Attached = Annotated[list[AttachedModel], Field(max_length=L.MAX_ATTACHED, description=f"objects held by links, at most {L.MAX_ATTACHED}")]
AllowedContacts = Annotated[
    list[Annotated[list[Name], Field(min_length=2, max_length=2)]],
    Field(max_length=L.MAX_LINKS, description="pairs of links / attached objects that may touch"),
]


def attached_objects(attached: list[AttachedModel] | None) -> list:
    return [a.to_library() for a in attached or ()]


Obstacles = Annotated[list[ObstacleModel], Field(max_length=L.MAX_OBSTACLES, description=f"at most {L.MAX_OBSTACLES} obstacles")]


def obstacle_dicts(obstacles: list[ObstacleModel] | None) -> list[dict]:
    """The library's bench-format obstacle dicts (unset fields left out, so its own checks apply)."""
    return [o.model_dump(exclude_none=True) for o in obstacles or ()]


def _check_obstacles(obstacles: list[ObstacleModel] | None) -> None:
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
    start: Vector
    goal: GoalModel
    goal_kind: typing.Literal["joints", "pose"] | None = None
    obstacles: Obstacles = []
    constraints: Constraints = []
    attached: Attached = []
    allowed_contacts: AllowedContacts = []
    options: PlanOptionsModel = Field(default_factory=PlanOptionsModel)  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _sizes(self):
        _check_obstacles(self.obstacles)
        return self


class IKRequest(BaseModel):
    """Inverse kinematics: joint values that put ``target.frame`` (default: the tip) at the target pose."""

    model_config = _example({"robot": "iiwa14", "target": {"position": [0.5, 0.0, 0.5], "quaternion_wxyz": [0.0, 0.0, 1.0, 0.0]}})
    robot: RobotId
    target: PoseModel
    method: armopt.ik.Method = armopt.ik.Method.LM
    q0: Vector | None = None
    obstacles: Obstacles | None = None
    attached: Attached = []
    n_solutions: int = Field(1, ge=1, le=32)
    weights: Annotated[list[Annotated[float, Field(ge=0, le=1e6)]], Field(min_length=6, max_length=6)] | None = None
    options: IKOptionsModel = Field(default_factory=IKOptionsModel)  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _sizes(self):
        _check_obstacles(self.obstacles)
        return self


Path = Annotated[list[Vector], Field(min_length=1, max_length=L.MAX_PATH_WAYPOINTS)]


class TimingRequest(BaseModel):
    """Time a joint path: give ``robot`` (its limits, scaled) or ``vmax``/``amax`` directly."""

    model_config = _example({"waypoints": [_START, _GOAL], "robot": "iiwa14", "sample_period": 0.05})
    waypoints: Path
    robot: RobotId | None = None
    vmax: Annotated[list[Rate], Field(min_length=1, max_length=L.MAX_JOINTS)] | Rate | None = None
    amax: Annotated[list[Rate], Field(min_length=1, max_length=L.MAX_JOINTS)] | Rate | None = None
    method: typing.Literal["spline", "trapezoid", "jerk_limited", "torque_limited"] = "spline"
    jmax: Annotated[list[Rate], Field(min_length=1, max_length=L.MAX_JOINTS)] | Rate | None = Field(
        None, description="jerk limits for jerk_limited [rad/s³] (default: armopt.timing.default_jerk_limits)"
    )
    payload: PayloadModel | None = None  # type: ignore[valid-type]  (torque_limited)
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


class Trajectory(BaseModel):
    model_config = _OPEN
    breaks: list[float]
    coefficients: list[list[list[float]]]
    joint_names: list[str] | None = None


class PlanReply(BaseModel):
    """A plan: ``success``, ``status``, the waypoints and the timed trajectory (piecewise cubic),
    and the optimizer's diagnostics."""

    model_config = _OPEN
    id: str
    created: float
    robot: str
    success: bool
    status: str
    message: str
    joint_names: list[str] | None = None
    waypoints: list[list[float]] | None = None
    trajectory: Trajectory | None = None
    duration: float | None = None
    diagnostics: dict[str, Any]


class StoredPlan(PlanReply):
    request: dict[str, Any]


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


class IKReply(BaseModel):
    model_config = _OPEN
    success: bool
    q: list[float] | None = None
    joint_names: list[str]
    frame: str


class TimingReply(BaseModel):
    model_config = _OPEN
    method: str
    duration: float
    trajectory: Trajectory
    max_violation: float
    samples: dict[str, list[Any]] | None = None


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

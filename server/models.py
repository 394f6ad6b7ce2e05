"""Request models. Options are generated from the library's own dataclasses (PlanOptions,
SQPParameters, IKOptions), so the API mirrors them field for field instead of a second schema."""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

import armopt
from armopt.ik import IKOptions
from armopt.timing.spline import DEFAULT_SUBDIVISIONS

#: Largest arrays a request may carry.
MAX_JOINTS = 64
MAX_WAYPOINTS = 10_000
MAX_OBSTACLES = 2_000

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vector = Annotated[list[FiniteFloat], Field(max_length=MAX_JOINTS)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
_MODELS: dict[type, type[BaseModel]] = {}


def model_of(cls: type) -> type[BaseModel]:
    """A pydantic model with the fields, types and defaults of dataclass ``cls`` (recursively).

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
        fields[f.name] = (tp, default)
    model = create_model(f"{cls.__name__}Model", __config__=_STRICT, __doc__=cls.__doc__, **fields)
    # A module attribute of its own name: pickle finds classes by name, and requests are pickled
    # to the solver processes (a nested model without one fails there).
    model.__module__ = __name__
    globals()[model.__name__] = model
    _MODELS[cls] = model
    return model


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


class PoseModel(BaseModel):
    model_config = _STRICT
    frame: str | None = None
    position: Vec3
    quaternion_wxyz: Vec4 = [1.0, 0.0, 0.0, 0.0]
    position_tolerance: FiniteFloat = 0.005
    orientation_tolerance: FiniteFloat = 0.05


class GoalModel(BaseModel):
    """A joint goal (``joints``) or a pose goal (``pose``); a bench file's goal has both, and then
    ``goal_kind`` on the request (default ``"joints"``) picks one."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    joints: Vector | None = None
    pose: PoseModel | None = None
    tolerance: FiniteFloat = 1e-3

    @model_validator(mode="after")
    def _one(self):
        if self.joints is None and self.pose is None:
            raise ValueError("goal needs 'joints' (a joint vector) or 'pose' ({frame, position, quaternion_wxyz})")
        return self


class PlanRequest(BaseModel):
    """A plan request in the bench problem format, with the robot given by id.

    Extra keys of a bench file (``id``, ``source``, ``description``) are accepted and kept with the plan.
    """

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    robot: str = Field(max_length=64)
    joint_names: Annotated[list[str], Field(max_length=MAX_JOINTS)] | None = None
    start: Vector
    goal: GoalModel
    goal_kind: typing.Literal["joints", "pose"] | None = None
    obstacles: Annotated[list[dict[str, Any]], Field(max_length=MAX_OBSTACLES)] = []
    options: PlanOptionsModel = Field(default_factory=PlanOptionsModel)  # type: ignore[valid-type]


class IKRequest(BaseModel):
    model_config = _STRICT
    robot: str = Field(max_length=64)
    target: PoseModel
    method: armopt.ik.Method = armopt.ik.Method.LM
    q0: Vector | None = None
    obstacles: Annotated[list[dict[str, Any]], Field(max_length=MAX_OBSTACLES)] | None = None
    n_solutions: int = Field(1, ge=1, le=32)
    weights: Annotated[list[FiniteFloat], Field(min_length=6, max_length=6)] | None = None
    options: IKOptionsModel = Field(default_factory=IKOptionsModel)  # type: ignore[valid-type]


class TimingRequest(BaseModel):
    """Time a joint path: give ``robot`` (its limits, scaled) or ``vmax``/``amax`` directly."""

    model_config = _STRICT
    waypoints: Annotated[list[Vector], Field(min_length=1, max_length=MAX_WAYPOINTS)]
    robot: str | None = None
    vmax: Vector | FiniteFloat | None = None
    amax: Vector | FiniteFloat | None = None
    method: typing.Literal["spline", "trapezoid", "jerk_limited", "torque_limited"] = "spline"
    jmax: Vector | FiniteFloat | None = Field(
        None, description="jerk limits for jerk_limited [rad/s³] (default: armopt.timing.default_jerk_limits)"
    )
    payload: PayloadModel | None = None  # type: ignore[valid-type]  (torque_limited)
    subdivisions: int = Field(DEFAULT_SUBDIVISIONS, ge=1, le=16, description="spline pieces per segment")
    velocity_scaling: FiniteFloat = Field(1.0, gt=0, le=1)
    acceleration_scaling: FiniteFloat = Field(1.0, gt=0, le=1)
    sample_period: FiniteFloat | None = Field(None, gt=0)


class CheckRequest(BaseModel):
    """Check one configuration (``q``) or a joint-space path (``path``, exact continuous check)."""

    model_config = _STRICT
    robot: str = Field(max_length=64)
    obstacles: Annotated[list[dict[str, Any]], Field(max_length=MAX_OBSTACLES)] = []
    q: Vector | None = None
    path: Annotated[list[Vector], Field(max_length=MAX_WAYPOINTS)] | None = None
    max_distance: FiniteFloat = Field(0.05, ge=0)

    @model_validator(mode="after")
    def _one(self):
        if (self.q is None) == (self.path is None):
            raise ValueError("give exactly one of 'q' (a configuration) or 'path' (a list of configurations)")
        return self


class RobotRegistration(BaseModel):
    """A robot to register: URDF (and SRDF) text plus the mesh files it names, base64-encoded,
    under the relative paths the URDF uses (``package://<pkg>/meshes/a.stl`` → ``meshes/a.stl``)."""

    model_config = _STRICT
    id: str = Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")
    urdf: str = Field(max_length=5_000_000)
    srdf: str | None = Field(None, max_length=5_000_000)
    files: dict[str, str] = Field(default_factory=dict, max_length=2_000)
    base_link: str | None = None
    tip_link: str | None = None

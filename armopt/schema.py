"""The one typed definition of what crosses a boundary (HTTP, files, processes).

The library's own dataclasses — :class:`~armopt.PlanOptions`, :class:`~armopt.JointGoal`,
:class:`~armopt.PoseGoal`, :class:`~armopt.PlanResult`, :class:`~armopt.TimedTrajectory`, … — carry
pydantic annotations (the bounds of every field), and :func:`adapter` gives the pydantic
``TypeAdapter`` of any of them: validation, JSON in and out, and the JSON schema (the service's
OpenAPI request and response bodies) all come from it. There is no second copy of a field.

The JSON encodings, one each:

* numpy arrays are (nested) lists of floats (:data:`Vector`, :data:`Matrix`, :data:`Array3`);
* a float that may be non-finite (``min_clearance`` when nothing was measured, an ``inf`` per-axis
  tolerance freeing that axis, TrajOpt's ``-inf`` "disabled") is ``null`` in JSON; reading ``null``
  back gives ``inf`` (:data:`Clearance`) or, in options, the library default;
* enums are their string values.

Options given partially (``{"sqp": {"qp_solver": "osqp"}}``) merge over the *library's* defaults —
the defaults of the enclosing object (``PlanOptions().sqp``, not ``SQPParameters()``) — in one
place, :func:`merge_over`, which :func:`over_defaults` / :func:`options` apply.

This module imports no other armopt module (every library module may import it).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Annotated, Any

import numpy as np
import orjson
from pydantic import (
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    Strict,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
    WrapValidator,
)

#: Largest absolute value of a joint value, position or coordinate [rad or m].
MAX_COORDINATE = 1e4
#: Largest absolute value of any other float (costs, coefficients, tolerances) [1].
MAX_FLOAT = 1e9
#: Entries of a joint vector [1].
MAX_JOINTS = 64
#: Length of names (frames, obstacles, joints, links) [characters].
MAX_NAME = 64
#: Links named in one object (touch links, padded links) [1].
MAX_LINKS = 256
#: ``PlanOptions.n_waypoints`` at a boundary [1]: one SQP iteration over 256 waypoints and the
#: largest scene the service allows takes well under a second here.
MAX_PLAN_WAYPOINTS = 256
#: Range of ``PlanOptions.time_limit`` at a boundary [s]: below 0.1 s the fixed costs (building the
#: problem, the reply) would be more than 10 % of it.
MIN_TIME_LIMIT, MAX_TIME_LIMIT = 0.1, 300.0
#: Range of velocity / acceleration / jerk limits [rad/s, rad/s², rad/s³].
MIN_RATE, MAX_RATE = 1e-6, 1e6
#: Vertices of one mesh [1].
MAX_MESH_VERTICES = 10_000

#: Options and requests refuse unknown keys; NaN and inf are not JSON.
STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
#: Results accept (and ignore) keys they do not know, so a newer server's reply still decodes.
LENIENT = ConfigDict(extra="ignore")

# Coordinates and lengths are numbers in JSON, strictly: ints and floats (numpy's too), but not
# true/false or "0.1", which pydantic's lax mode would take as 1.0 or 0.1 without a word.
Coordinate = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Length = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0, le=MAX_COORDINATE)]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]


def _finite_or_none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _none_is_inf(x):
    return math.inf if x is None else x


def _null_default(s: dict) -> None:
    """A non-finite default is ``null`` in the JSON schema too (JSON has no inf)."""
    if isinstance(s.get("default"), float) and not math.isfinite(s["default"]):
        s["default"] = None


def _floats(v) -> list:
    return np.asarray(v, dtype=float).tolist()


_NUMBER = {"type": "number"}


def _array_schema(ndim: int, inner: dict | None = None) -> dict:
    s = inner or _NUMBER
    for _ in range(ndim):
        s = {"type": "array", "items": s}
    return s


def _array(ndim: int, description: str):
    """An ``ndim``-dimensional float array: validated to an ndarray, JSON as nested lists of floats."""

    def validate(v):
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"must be {description} (numbers); {exc}") from None
        if a.ndim != ndim:
            raise ValueError(f"must be {description}; got an array of shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"must be {description} of finite numbers")
        return a

    return Annotated[
        np.ndarray,
        PlainValidator(validate),
        # JSON: lists of floats; Python (dump_python, and :func:`dump_json` through orjson) keeps the array.
        PlainSerializer(_floats, return_type=list, when_used="json"),
        WithJsonSchema({**_array_schema(ndim), "description": description}),
    ]


#: (n,) floats, e.g. a configuration [rad or m].
Vector = _array(1, "a list of numbers")
#: (T, n) floats, e.g. waypoints.
Matrix = _array(2, "a list of rows of numbers")
#: (K, 4, n) floats, e.g. a trajectory's cubic coefficients.
Array3 = _array(3, "a list of lists of rows of numbers")


#: A joint vector given by a user (any array-like in Python; in JSON at most :data:`MAX_JOINTS` coordinates).
JointVector = Annotated[
    Any,
    PlainValidator(lambda v: np.asarray(_JOINTS.validate_python(v), dtype=float)),
    PlainSerializer(_floats, return_type=list),
    WithJsonSchema(
        {
            "type": "array",
            "items": {"type": "number", "minimum": -MAX_COORDINATE, "maximum": MAX_COORDINATE},
            "minItems": 1,
            "maxItems": MAX_JOINTS,
        }
    ),
]
_JOINTS = TypeAdapter(Annotated[list[Coordinate], Field(min_length=1, max_length=MAX_JOINTS)], config=STRICT)

_Vec3List = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
_QuatList = Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e3, le=1e3)]], Field(min_length=4, max_length=4)]


def _fixed(items: Any, n: int, description: str):
    """``n`` numbers (a tuple of floats; any array-like in Python), JSON a list."""
    check: TypeAdapter[Any] = TypeAdapter(items, config=STRICT)
    return Annotated[
        Any,
        PlainValidator(lambda v: tuple(check.validate_python(_floats(v) if isinstance(v, np.ndarray) else v))),
        PlainSerializer(_floats, return_type=list),
        WithJsonSchema({**check.json_schema(), "description": description}),
    ]


#: (3,) position [m].
Vec3 = _fixed(_Vec3List, 3, "x, y, z [m]")
#: (4,) unit quaternion, w first (normalized by the library).
Quaternion = _fixed(_QuatList, 4, "unit quaternion w, x, y, z")
#: (3,) positive lengths [m].
Size3 = _fixed(Annotated[list[Length], Field(min_length=3, max_length=3)], 3, "full side lengths x, y, z [m]")
#: (k, 3) points [m].
Points = Annotated[
    Any,
    PlainValidator(lambda v: np.asarray(_POINTS.validate_python(_floats(v) if isinstance(v, np.ndarray) else v), dtype=float)),
    PlainSerializer(_floats, return_type=list),
    WithJsonSchema({**TypeAdapter(Annotated[list[_Vec3List], Field(min_length=4, max_length=MAX_MESH_VERTICES)]).json_schema()}),
]
_POINTS = TypeAdapter(Annotated[list[_Vec3List], Field(min_length=4, max_length=MAX_MESH_VERTICES)], config=STRICT)


_AXES = TypeAdapter(Annotated[list[Annotated[float, Field(gt=0, le=1e3)] | None], Field(min_length=3, max_length=3)], config=STRICT)


def _axes(v):
    if isinstance(v, (tuple, np.ndarray)):
        v = [_finite_or_none(x) for x in v]
    return tuple(math.inf if x is None else float(x) for x in _AXES.validate_python(v))


def _tolerance(upper: float, description: str):
    """A scalar bound on an error's norm, or three per-axis bounds (``inf`` — JSON ``null`` — frees an axis)."""
    scalar = TypeAdapter(Annotated[float, Field(allow_inf_nan=False, gt=0, le=upper)], config=STRICT)

    def validate(v):
        return _axes(v) if isinstance(v, (list, tuple, np.ndarray)) else scalar.validate_python(v)

    def serialize(v):
        return float(v) if np.ndim(v) == 0 else [_finite_or_none(x) for x in np.asarray(v, dtype=float)]

    return Annotated[
        Any,
        PlainValidator(validate),
        PlainSerializer(serialize),
        WithJsonSchema({"anyOf": [scalar.json_schema(), _AXES.json_schema()], "description": description}),
    ]


PositionTolerance = _tolerance(1.0, "[m]: a bound on the error's norm, or three per goal-frame axis (null frees one)")
OrientationTolerance = _tolerance(math.pi, "[rad]: a bound on the error's norm, or three per goal-frame axis (null frees one)")
#: Per-axis tolerances only (path constraints).
AxisTolerances = Annotated[
    Any,
    PlainValidator(_axes),
    PlainSerializer(lambda v: [_finite_or_none(x) for x in np.asarray(v, dtype=float)]),
    WithJsonSchema(
        {
            "type": "array",
            "items": {"anyOf": [{"type": "number", "exclusiveMinimum": 0, "maximum": 1e3}, {"type": "null"}]},
            "minItems": 3,
            "maxItems": 3,
            "description": "three per-axis tolerances; null frees an axis",
        }
    ),
]

#: A measured distance that may be non-finite (nothing measured: NaN, nothing near: inf) [m]:
#: JSON ``null``, read back as ``inf``.
Clearance = Annotated[
    float,
    BeforeValidator(_none_is_inf),
    PlainSerializer(_finite_or_none, return_type=float | None),
    WithJsonSchema({"anyOf": [_NUMBER, {"type": "null"}], "description": "[m]; null: nothing measured or nothing within range"}),
    Field(json_schema_extra=_null_default),
]


#: A computed number that may come out non-finite (a cost or violation of a diverged solve): JSON
#: ``null`` then, read back as NaN.
Measured = Annotated[
    float,
    BeforeValidator(lambda x: math.nan if x is None else x),
    PlainSerializer(_finite_or_none, return_type=float | None),
    WithJsonSchema({"anyOf": [_NUMBER, {"type": "null"}], "description": "null: not a finite number"}),
]


#: An option that may be non-finite (TrajOpt's ``-inf``: "disabled"): JSON ``null`` is the library
#: default (a JSON client practically disables such a rule with its lowest value, ``-1``).
def NonFinite(low: float, high: float) -> Any:  # noqa: N802  (a type factory)
    return Annotated[
        Annotated[float, Field(ge=low, le=high)],
        PlainSerializer(_finite_or_none, return_type=float | None),
        WithJsonSchema(
            {"anyOf": [{"type": "number", "minimum": low, "maximum": high}, {"type": "null"}], "description": "null: the library default"}
        ),
        Field(json_schema_extra=_null_default),
    ]


# ------------------------------------------------------------------------------------ adapters


@functools.cache
def adapter(tp: Any) -> TypeAdapter:
    """The pydantic ``TypeAdapter`` of a boundary type (built once)."""
    return TypeAdapter(tp)


def dump_json(value: Any, tp: Any = None) -> bytes:
    """``value`` as JSON (its type's one encoding): the adapter's Python form, arrays written by
    orjson (a third faster than pydantic's own JSON for a plan's thousands of floats, same text)."""
    data = adapter(_type(value, tp)).dump_python(value)
    return orjson.dumps(data, option=orjson.OPT_SERIALIZE_NUMPY)


def dump(value: Any, tp: Any = None, **kw) -> Any:
    """``value`` as JSON-ready Python data (lists, dicts, floats, None); ``kw`` as for pydantic's
    ``dump_python`` (e.g. ``exclude_none=True``)."""
    return adapter(_type(value, tp)).dump_python(value, mode="json", **kw)


def _type(value: Any, tp: Any) -> Any:
    return tp if tp is not None else type(value)


def load(tp: Any, data: Any) -> Any:
    """Validate JSON-ready data (or JSON text/bytes) as ``tp``.

    Raises:
        InvalidInputError: what was wrong, field by field.
    """
    from armopt.errors import InvalidInputError

    try:
        if isinstance(data, (str, bytes, bytearray)):
            data = orjson.loads(data)  # then validated as Python data: ~25 % faster than validate_json here
        return adapter(tp).validate_python(data)
    except orjson.JSONDecodeError as exc:
        raise InvalidInputError(f"invalid {getattr(tp, '__name__', tp)}: not JSON ({exc})") from None
    except ValidationError as exc:
        raise InvalidInputError(f"invalid {getattr(tp, '__name__', tp)}: {describe(exc)}") from None


def describe(exc: ValidationError, limit: int = 10) -> str:
    """A validation error as ``field: message; ...``."""
    parts = []
    for e in exc.errors()[:limit]:
        where = ".".join(str(x) for x in e.get("loc", ()) if isinstance(x, int) or str(x).isidentifier())
        parts.append(f"{where}: {e.get('msg')}" if where else str(e.get("msg")))
    return "; ".join(parts)


# ------------------------------------------------------------------------------------ options


def _strip_nulls(default, data: dict) -> dict:
    """``data`` without the ``null`` values of fields whose default is not None (null: "the default")."""
    out = {}
    for k, v in data.items():
        d = getattr(default, k, None)
        if v is None and d is not None:
            continue
        out[k] = _strip_nulls(d, v) if dataclasses.is_dataclass(d) and isinstance(v, dict) else v
    return out


def merge_over(default, given: dict, validated):
    """``default`` with exactly the fields of ``given`` (the user's partial JSON) replaced by their
    validated values, recursively into nested options: what a field was not given keeps the
    default of the object it sits in."""
    changes = {}
    for k in given:
        d, v = getattr(default, k), getattr(validated, k)
        if dataclasses.is_dataclass(d) and not isinstance(d, type) and isinstance(given[k], dict):
            v = merge_over(d, given[k], v)
        changes[k] = v
    return dataclasses.replace(default, **changes)


def over_defaults(default_factory) -> WrapValidator:
    """The validator of an options field: a JSON object given for it is merged over
    ``default_factory()`` (:func:`merge_over`); an instance is taken as it is. Use it as
    ``Annotated[PlanOptions, over_defaults(PlanOptions)]``."""

    def validate(value, handler):
        if not isinstance(value, dict):
            return handler(value)
        default = default_factory()
        given = _strip_nulls(default, value)
        return merge_over(default, given, handler(given))

    return WrapValidator(validate)


def options(cls: type, default_factory=None) -> Any:
    """``cls`` (an options dataclass) as a boundary type whose partial input merges over
    ``default_factory()`` (default: ``cls()``)."""
    return Annotated[cls, over_defaults(default_factory or cls)]

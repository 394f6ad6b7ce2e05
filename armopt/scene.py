"""Scene: named obstacles (box, sphere, cylinder, capsule, convex mesh) in the world frame."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import trimesh
from pydantic import Field

from armopt import schema
from armopt._validate import as_float_array, as_float_list, positive_float
from armopt.errors import ArmoptError, SceneError, UnknownNameError
from armopt.transforms import matrix_to_pose, pose_to_matrix


class Shape(str, Enum):
    """Obstacle shapes. A cylinder's and a capsule's axis is their local z, centred on the origin."""

    BOX = "box"
    SPHERE = "sphere"
    CYLINDER = "cylinder"
    CAPSULE = "capsule"
    MESH = "mesh"


@dataclass(frozen=True)
class Obstacle:
    """One obstacle.

    Attributes:
        name: unique within its scene.
        shape: a :class:`Shape`.
        T_world_obstacle: 4×4 pose.
        size: box full side lengths (3,) [m].
        radius: sphere/cylinder/capsule radius [m].
        length: cylinder/capsule length along local z [m] (a capsule's straight part).
        vertices, faces: a mesh obstacle's convex hull, in its frame [m].
        padding: margin the robot must keep from it beyond the planner's own clearance [m]: the
            checker sees the obstacle grown by it (:meth:`grown`).
    """

    name: str
    shape: Shape
    T_world_obstacle: np.ndarray
    size: np.ndarray | None = None
    radius: float | None = None
    length: float | None = None
    vertices: np.ndarray | None = field(default=None, repr=False)
    faces: np.ndarray | None = field(default=None, repr=False)
    padding: float = 0.0

    def grown(self) -> Obstacle:
        """The obstacle grown by its padding (a shape that contains obstacle ⊕ ball(padding)): a box's
        sides, round shapes' radius and a cylinder's length grow, a mesh hull's vertices each become a
        polytope circumscribing the ball."""
        p = float(self.padding)
        if p == 0.0:
            return self
        out: dict[str, Any] = {"padding": 0.0}
        if self.shape is Shape.BOX:
            out["size"] = self._dimension(self.size, "size") + 2 * p
        elif self.shape is Shape.MESH:
            vertices = self._dimension(self.vertices, "vertices")
            ball = trimesh.creation.icosphere(subdivisions=1)
            inradius = float(np.min(np.abs(np.einsum("ij,ij->i", ball.face_normals, ball.triangles[:, 0]))))
            hull = trimesh.convex.convex_hull((vertices[:, None, :] + ball.vertices[None] * (p / inradius)).reshape(-1, 3))
            out["vertices"], out["faces"] = np.asarray(hull.vertices, dtype=float), np.asarray(hull.faces, dtype=np.int64)
        else:
            out["radius"] = self._dimension(self.radius, "radius") + p
            if self.shape is Shape.CYLINDER:
                out["length"] = self._dimension(self.length, "length") + 2 * p
        return dataclasses.replace(self, **out)

    def _dimension(self, value, name: str):
        if value is None:
            raise SceneError(f"obstacle {self.name!r} is a {self.shape.value} without its {name}; build obstacles with Scene.add_*")
        return value

    def spec(self) -> ObstacleSpec:
        """The obstacle as the bench format describes it (a mesh by its hull's vertices and faces);
        its JSON is ``armopt.schema.dump(obstacle.spec())``."""
        position, quat = matrix_to_pose(self.T_world_obstacle)
        mesh = self.vertices is not None and self.faces is not None
        return ObstacleSpec(
            self.shape.value,
            self.name,
            None if self.size is None else tuple(self.size.tolist()),
            self.radius,
            self.length,
            self.vertices if mesh else None,
            self.faces.tolist() if self.faces is not None and mesh else None,
            tuple(position.tolist()),
            tuple(quat.tolist()),
            self.padding,
        )


Face = Annotated[list[Annotated[int, Field(ge=0, lt=schema.MAX_MESH_VERTICES)]], Field(min_length=3, max_length=3)]


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle in the bench format (problem files, the REST API): ``shape`` and its dimensions
    (box: ``size``; sphere: ``radius``; cylinder, capsule: ``radius`` and ``length``; mesh:
    ``vertices``, its convex hull is used), at ``position`` with orientation ``quaternion_wxyz`` [m].
    :meth:`Scene.add` takes it (or the same keys as a dict)."""

    __pydantic_config__ = schema.STRICT

    shape: Literal["box", "sphere", "cylinder", "capsule", "mesh"]
    name: schema.Name | None = None
    size: schema.Size3 | None = None
    radius: schema.Length | None = None
    length: schema.Length | None = None
    vertices: schema.Points | None = None
    faces: Annotated[list[Face], Field(max_length=2 * schema.MAX_MESH_VERTICES)] | None = None
    position: schema.Vec3 = (0.0, 0.0, 0.0)
    quaternion_wxyz: schema.Quaternion = (1.0, 0.0, 0.0, 0.0)
    padding: Annotated[float, Field(ge=0, le=1, description="margin the robot keeps from it beyond d_safe [m]")] = 0.0

    def __post_init__(self):
        missing = [k for k in _NEEDS[self.shape] if getattr(self, k) is None]
        if missing:
            raise SceneError(f"a {self.shape} needs {', '.join(_NEEDS[self.shape])}; missing {', '.join(missing)}")

    def fields(self) -> dict:
        """The bench-format keys it sets (unset dimensions left out)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}


class Scene:
    """An ordered set of named obstacles.

    Example:
        >>> scene = Scene()
        >>> scene.add_box("table", size=(1.0, 1.0, 0.05), position=(0.5, 0, -0.03))
        >>> scene.names
        ['table']

    ``version`` increases at every change, so a :class:`~armopt.CollisionChecker` knows to rebuild.
    Every ``add_*`` takes ``padding=`` [m]: the margin the robot must keep from that obstacle (on top
    of the planner's ``d_safe``; checks see it grown by it, :meth:`Obstacle.grown`).
    """

    def __init__(self, obstacles: Iterable[Obstacle] = ()):
        self._obstacles: dict[str, Obstacle] = {}
        self.version = 0
        for ob in obstacles:
            self._insert(ob, replace=False)

    # ------------------------------------------------------------------ adding and removing
    def add_box(
        self,
        name: str,
        size,
        position=(0.0, 0.0, 0.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
        *,
        replace: bool = False,
        padding: float = 0.0,
    ) -> Obstacle:
        """Add a box with full side lengths ``size`` (3,) [m], centred at ``position``."""
        s = _checked(lambda: as_float_list(size, f"box {name!r} size", 3))
        if min(s) <= 0:
            raise SceneError(f"box {name!r} size must be three positive side lengths [m]; got {s}")
        return self._insert(Obstacle(name, Shape.BOX, _pose(name, position, quaternion_wxyz), size=np.array(s)), replace, padding)

    def add_sphere(self, name: str, radius: float, position=(0.0, 0.0, 0.0), *, replace: bool = False, padding: float = 0.0) -> Obstacle:
        """Add a sphere of ``radius`` [m] centred at ``position``."""
        r = _checked(lambda: positive_float(radius, f"sphere {name!r} radius"))
        return self._insert(Obstacle(name, Shape.SPHERE, _pose(name, position, (1.0, 0, 0, 0)), radius=r), replace, padding)

    def add_cylinder(
        self,
        name: str,
        radius: float,
        length: float,
        position=(0.0, 0.0, 0.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
        *,
        replace: bool = False,
        padding: float = 0.0,
    ) -> Obstacle:
        """Add a cylinder (axis: local z, centred) of ``radius`` and ``length`` [m]."""
        r = _checked(lambda: positive_float(radius, f"cylinder {name!r} radius"))
        h = _checked(lambda: positive_float(length, f"cylinder {name!r} length"))
        return self._insert(Obstacle(name, Shape.CYLINDER, _pose(name, position, quaternion_wxyz), radius=r, length=h), replace, padding)

    def add_capsule(
        self,
        name: str,
        radius: float,
        length: float,
        position=(0.0, 0.0, 0.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
        *,
        replace: bool = False,
        padding: float = 0.0,
    ) -> Obstacle:
        """Add a capsule: a segment of ``length`` along local z, rounded by ``radius`` [m]."""
        r = _checked(lambda: positive_float(radius, f"capsule {name!r} radius"))
        h = _checked(lambda: positive_float(length, f"capsule {name!r} length", allow_zero=True))
        return self._insert(Obstacle(name, Shape.CAPSULE, _pose(name, position, quaternion_wxyz), radius=r, length=h), replace, padding)

    def add_mesh(
        self,
        name: str,
        path_or_trimesh,
        position=(0.0, 0.0, 0.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
        *,
        scale: float = 1.0,
        replace: bool = False,
        padding: float = 0.0,
    ) -> Obstacle:
        """Add a mesh obstacle (a file trimesh reads, or a ``trimesh.Trimesh``).

        The obstacle is the mesh's **convex hull**: signed distance is only exact for convex bodies.
        Split a concave object into convex parts (e.g. ``trimesh.decomposition``) and add each.
        """
        if isinstance(path_or_trimesh, trimesh.Trimesh):
            mesh = path_or_trimesh
        else:
            try:
                loaded = trimesh.load(str(Path(path_or_trimesh)), force="mesh")
            except Exception as exc:
                raise SceneError(f"mesh obstacle {name!r}: cannot read {path_or_trimesh!r}: {exc}") from exc
            if not isinstance(loaded, trimesh.Trimesh):
                raise SceneError(f"mesh obstacle {name!r}: {path_or_trimesh!r} holds no triangle mesh (got a {type(loaded).__name__})")
            mesh = loaded
        s = _checked(lambda: positive_float(scale, f"mesh {name!r} scale"))
        return self._add_hull(name, np.asarray(mesh.vertices) * s, _pose(name, position, quaternion_wxyz), replace, padding)

    def _add_hull(self, name: str, points: np.ndarray, T: np.ndarray, replace: bool, padding: float = 0.0) -> Obstacle:
        try:
            hull = trimesh.convex.convex_hull(points)
        except Exception as exc:
            raise SceneError(f"mesh obstacle {name!r}: its points span no volume ({exc})") from exc
        if len(hull.vertices) < 4 or hull.volume <= 0:
            raise SceneError(f"mesh obstacle {name!r}: its convex hull has no volume")
        ob = Obstacle(name, Shape.MESH, T, vertices=np.asarray(hull.vertices, dtype=float), faces=np.asarray(hull.faces, dtype=np.int64))
        return self._insert(ob, replace, padding)

    def remove(self, name: str) -> Obstacle:
        """Remove and return the obstacle ``name``."""
        try:
            ob = self._obstacles.pop(name)
        except KeyError:
            raise UnknownNameError("obstacle", name, self._obstacles) from None
        self.version += 1
        return ob

    def clear(self) -> None:
        self._obstacles.clear()
        self.version += 1

    def _insert(self, ob: Obstacle, replace: bool, padding: float = 0.0) -> Obstacle:
        if not isinstance(ob.name, str) or not ob.name:
            raise SceneError(f"an obstacle needs a non-empty string name; got {ob.name!r}")
        if padding:
            p = _checked(lambda: positive_float(padding, f"obstacle {ob.name!r} padding", allow_zero=True))
            ob = dataclasses.replace(ob, padding=p)
        if ob.name in self._obstacles and not replace:
            raise SceneError(f"an obstacle named {ob.name!r} exists already; remove it first or pass replace=True")
        self._obstacles[ob.name] = ob
        self.version += 1
        return ob

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return len(self._obstacles)

    def __iter__(self):
        return iter(list(self._obstacles.values()))

    def __contains__(self, name: object) -> bool:
        return name in self._obstacles

    def __getitem__(self, name: str) -> Obstacle:
        try:
            return self._obstacles[name]
        except KeyError:
            raise UnknownNameError("obstacle", name, self._obstacles) from None

    @property
    def names(self) -> list[str]:
        return list(self._obstacles)

    def copy(self) -> Scene:
        return Scene(self._obstacles.values())

    # ------------------------------------------------------------------ bench format
    @classmethod
    def from_obstacles(cls, obstacles: Iterable[Mapping | ObstacleSpec]) -> Scene:
        """A scene from the bench format's obstacle list (``shared/bench/README.md``).

        Each entry: ``name``, ``shape`` (box | sphere | cylinder | capsule | mesh), its dimensions
        (``size``; ``radius``; ``radius`` + ``length``; ``vertices`` (+ ``faces``)), ``position`` and
        optionally ``quaternion_wxyz``.
        """
        scene = cls()
        if isinstance(obstacles, (str, bytes, Mapping)):
            raise SceneError("obstacles must be a list of obstacle objects")
        for i, ob in enumerate(obstacles):
            scene.add(ob, index=i)
        return scene

    def add(self, ob: Mapping | ObstacleSpec, *, index: int | None = None) -> Obstacle:
        """Add one obstacle given as an :class:`ObstacleSpec` or a bench-format dict."""
        where = f"obstacle #{index}" if index is not None else "obstacle"
        if isinstance(ob, ObstacleSpec):
            ob = ob.fields()
        if not isinstance(ob, Mapping):
            raise SceneError(f"{where} must be an object with name, shape, position, ...; got {type(ob).__name__}")
        name = ob.get("name", f"obstacle_{index if index is not None else len(self)}")
        shape = ob.get("shape")
        need = _NEEDS.get(shape) if isinstance(shape, str) else None
        if need is None:
            raise SceneError(f"{where} ({name!r}): shape must be one of {list(_NEEDS)}; got {shape!r}")
        pos = ob.get("position", (0.0, 0.0, 0.0))
        quat = ob.get("quaternion_wxyz", (1.0, 0.0, 0.0, 0.0))
        missing = [k for k in need if k not in ob]
        if missing:
            raise SceneError(f"{where} ({name!r}): a {shape} needs {', '.join(need)}; missing {', '.join(missing)}")
        pad = ob.get("padding", 0.0)
        if shape == "box":
            return self.add_box(name, ob["size"], pos, quat, padding=pad)
        if shape == "sphere":
            return self.add_sphere(name, ob["radius"], pos, padding=pad)
        if shape == "cylinder":
            return self.add_cylinder(name, ob["radius"], ob["length"], pos, quat, padding=pad)
        if shape == "capsule":
            return self.add_capsule(name, ob["radius"], ob["length"], pos, quat, padding=pad)
        pts = _checked(lambda: as_float_array(ob["vertices"], f"mesh {name!r} vertices", (None, 3)))
        return self._add_hull(name, pts, _pose(name, pos, quat), replace=False, padding=pad)

    def to_obstacles(self) -> list[dict]:
        """The scene as a bench-format obstacle list (round-trips through :meth:`from_obstacles`)."""
        return [schema.dump(ob.spec(), exclude_none=True) for ob in self._obstacles.values()]

    def __repr__(self) -> str:
        return f"Scene({len(self)} obstacles: {self.names[:8]}{'...' if len(self) > 8 else ''})"


#: What each shape of the bench format needs besides its pose.
_NEEDS = {
    Shape.BOX.value: ("size",),
    Shape.SPHERE.value: ("radius",),
    Shape.CYLINDER.value: ("radius", "length"),
    Shape.CAPSULE.value: ("radius", "length"),
    Shape.MESH.value: ("vertices",),
}


def _checked(fn):
    try:
        return fn()
    except SceneError:
        raise
    except ArmoptError as exc:
        raise SceneError(str(exc)) from exc


def _pose(name: str, position, quaternion_wxyz) -> np.ndarray:
    try:
        return pose_to_matrix(position, quaternion_wxyz)
    except ArmoptError as exc:
        raise SceneError(f"obstacle {name!r}: {exc}") from exc

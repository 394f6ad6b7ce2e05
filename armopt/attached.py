"""Grasped objects and margins: bodies that move with a link, per-link padding, allowed contacts.

An :class:`AttachedObject` is given with the keywords of ``Scene.add_*`` (its pose in the link's
frame). :func:`robot_with` returns a *view* of the robot whose collision bodies include the
attached objects (and padded links), so that everything that reads the robot's collision bodies (``armopt.collision.robot_geometry.collision_bodies``) — the
optimizer's discrete and swept collision terms, the exact validation of the path and the timed
trajectory, start/goal checks, IK's collision rejection — treats an attached object like a link
piece: against the scene and against the robot's links, except its own link, its ``touch_links``
and the pairs in ``allowed_contacts``.

Padding: a padded link's pieces are replaced by their hulls grown by the padding (each vertex
replaced by a polytope circumscribing the ball of that radius, so the grown hull contains the
piece ⊕ ball); their verdicts are then taken on that grown hull (conservative: at least the
padding from the link's convex pieces, which contain its mesh).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
import trimesh
from pydantic import Field, PlainValidator
from pydantic.json_schema import SkipJsonSchema

from armopt import schema
from armopt._validate import positive_float
from armopt.collision.geometry import ConvexGeometry, primitive_points
from armopt.collision.robot_geometry import ExactGeometry, LinkCollision, collision_bodies, use_bodies
from armopt.errors import InvalidInputError, SceneError, UnknownNameError

_SHAPES = ("box", "sphere", "cylinder", "capsule", "mesh")


def _no_mesh(v):
    if v is not None:
        raise ValueError("a mesh file cannot be sent; send its convex hull's 'vertices' (armopt.client does)")
    return v


#: A mesh (file or Trimesh) stays in Python: at a boundary only its hull's vertices cross.
_NoMesh = Annotated[SkipJsonSchema[Any], PlainValidator(_no_mesh), Field(exclude=True)]


@dataclass(frozen=True)
class AttachedObject:
    """An object held by (moving with) a link of the robot.

    Attributes:
        name: its name (contacts report it; must differ from every link name).
        link: the link it moves with.
        shape: ``"box"``, ``"sphere"``, ``"cylinder"``, ``"capsule"`` or ``"mesh"``.
        size: a box's full side lengths (3,) [m]; radius, length: round shapes' [m].
        mesh: a mesh file or ``trimesh.Trimesh`` (its convex hull is used, as for mesh obstacles);
            vertices: the hull's points (k, 3) [m] instead of a mesh.
        position, quaternion_wxyz: its pose in the link's frame (T_link_object) [m].
        touch_links: links it may touch (the fingers holding it).
    """

    __pydantic_config__ = schema.STRICT  # JSON: a mesh crosses a boundary as its hull's vertices

    name: schema.Name
    link: schema.Name
    shape: Literal["box", "sphere", "cylinder", "capsule", "mesh"]
    size: schema.Size3 | None = None
    radius: schema.Length | None = None
    length: schema.Length | None = None
    mesh: _NoMesh = field(default=None, repr=False)
    vertices: schema.Points | None = None
    position: schema.Vec3 = (0.0, 0.0, 0.0)
    quaternion_wxyz: schema.Quaternion = (1.0, 0.0, 0.0, 0.0)
    touch_links: Annotated[tuple[schema.Name, ...], Field(max_length=schema.MAX_LINKS)] = ()


def _object_body(robot, a: AttachedObject, index: int) -> LinkCollision:
    from armopt.scene import Scene

    where = f"attached[{index}] ({getattr(a, 'name', '?')!r})"
    if not isinstance(a, AttachedObject):
        raise InvalidInputError(f"attached[{index}] must be an armopt.AttachedObject; got {type(a).__name__}")
    if not isinstance(a.name, str) or not a.name:
        raise InvalidInputError(f"{where}: name must be a non-empty string")
    if a.shape not in _SHAPES:
        raise InvalidInputError(f"{where}: shape must be one of {list(_SHAPES)}; got {a.shape!r}")
    if a.link not in robot.frame_names:  # a link, or any other frame (a joint's, a tool frame)
        raise UnknownNameError("link", a.link, robot.link_names)
    for t in a.touch_links:
        if t not in robot.frame_names:
            raise UnknownNameError("touch link", t, robot.link_names)
    s = Scene()  # the Scene's own checks of every keyword, the pose in the link frame
    if a.shape == "box":
        ob = s.add_box(a.name, a.size, a.position, a.quaternion_wxyz)
    elif a.shape == "sphere":
        ob = s.add_sphere(a.name, _given(a.radius, f"sphere {a.name!r} radius"), a.position)
    elif a.shape == "cylinder":
        r, h = _given(a.radius, f"cylinder {a.name!r} radius"), _given(a.length, f"cylinder {a.name!r} length")
        ob = s.add_cylinder(a.name, r, h, a.position, a.quaternion_wxyz)
    elif a.shape == "capsule":
        r, h = _given(a.radius, f"capsule {a.name!r} radius"), _given(a.length, f"capsule {a.name!r} length")
        ob = s.add_capsule(a.name, r, h, a.position, a.quaternion_wxyz)
    elif a.mesh is not None:
        ob = s.add_mesh(a.name, a.mesh, a.position, a.quaternion_wxyz)
    elif a.vertices is not None:
        ob = s.add({"name": a.name, "shape": "mesh", "vertices": a.vertices, "position": a.position, "quaternion_wxyz": a.quaternion_wxyz})
    else:
        raise InvalidInputError(f"{where}: a mesh needs mesh (a file or trimesh.Trimesh) or vertices")
    T = ob.T_world_obstacle  # here: T_link_object
    empty = (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    if a.shape == "mesh":
        local, faces = ob.vertices, ob.faces
        if local is None or faces is None:  # Scene gives every mesh obstacle its hull's vertices and faces
            raise SceneError(f"{where}: the mesh obstacle built from it has no hull vertices and faces")
        exact = ExactGeometry(local @ T[:3, :3].T + T[:3, 3], faces, [])
    else:
        local = primitive_points(a.shape, size=ob.size, radius=ob.radius, length=ob.length)
        if a.shape == "capsule":
            exact = None  # no exact capsule in the verdicts: its circumscribed piece decides (conservative)
        else:
            params = ob.size if a.shape == "box" else np.array([ob.radius, ob.length or 0.0, 0.0])
            exact = ExactGeometry(*empty, [(a.shape, np.asarray(params, dtype=float), T)])
    fid = robot.frame_id(a.link)
    geometry = ConvexGeometry.from_points(local @ T[:3, :3].T + T[:3, 3])
    return LinkCollision(a.name, geometry, fid, int(robot.chain.frame_joint[fid]), 0, exact)


def _given(value: float | None, what: str) -> float:
    """A round shape's radius or length, which it needs (the Scene's message for a missing one)."""
    if value is None:
        raise SceneError(f"{what} must be a number; got None")
    return value


def _grown(geometry: ConvexGeometry, padding: float) -> ConvexGeometry:
    """The hull of ``geometry`` grown by ``padding`` [m] (contains geometry ⊕ ball(padding))."""
    ball = trimesh.creation.icosphere(subdivisions=1)
    inradius = float(np.min(np.abs(np.einsum("ij,ij->i", ball.face_normals, ball.triangles[:, 0]))))
    dirs = ball.vertices * (padding / inradius)
    return ConvexGeometry.from_points((geometry.vertices[:, None, :] + dirs[None]).reshape(-1, 3))


def robot_with(robot, attached=None, link_padding=None, allowed_contacts=None):
    """``robot`` itself when nothing is asked, else a view of it with the attached objects as extra
    collision bodies, padded links grown, and the allowed pairs disabled (the robot is not changed).

    Args:
        attached: :class:`AttachedObject` list.
        link_padding: ``{link: padding [m]}``.
        allowed_contacts: pairs ``(a, b)`` of link / attached-object names that may touch.

    Raises:
        InvalidInputError, UnknownNameError: malformed objects, unknown links, bad paddings.
    """
    if attached is not None and not isinstance(attached, (list, tuple)):
        raise InvalidInputError(f"attached must be a list of armopt.AttachedObject; got {type(attached).__name__}")
    if link_padding is not None and not isinstance(link_padding, dict):
        raise InvalidInputError(f"link_padding must be a dict {{link: padding [m]}}; got {type(link_padding).__name__}")
    attached = list(attached or ())
    pads = dict(link_padding or {})
    pairs = list(allowed_contacts or ())
    if not attached and not any(pads.values()) and not pairs:
        return robot
    own = collision_bodies(robot)
    body_names = {c.link for c in own}
    bodies = []
    for link, p in pads.items():
        if link not in body_names:
            raise UnknownNameError("collision link", link, sorted(body_names))
        p = positive_float(p, f"link_padding[{link!r}]", allow_zero=True)
        if p > 1.0:
            raise InvalidInputError(f"link_padding[{link!r}] must be at most 1 m; got {p}")
    for c in own:
        p = float(pads.get(c.link, 0.0))
        bodies.append(c if p == 0.0 else LinkCollision(c.link, _grown(c.geometry, p), c.frame_id, c.joint, c.piece, None))
    disabled = set(robot.disabled_collision_pairs)
    names = set(body_names)
    for i, a in enumerate(attached):
        body = _object_body(robot, a, i)
        if a.name in names:
            raise InvalidInputError(f"attached[{i}]: the name {a.name!r} is already a link or another attached object")
        names.add(a.name)
        bodies.append(body)
        for t in (a.link, *a.touch_links):
            disabled.add(tuple(sorted((a.name, t))))
    for k, pair in enumerate(pairs):
        if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not all(isinstance(x, str) for x in pair):
            raise InvalidInputError(f"allowed_contacts[{k}] must be a pair of link / attached-object names; got {pair!r}")
        for x in pair:
            if x not in names:
                raise UnknownNameError("link or attached object", x, sorted(names))
        disabled.add(tuple(sorted(pair)))
    view = copy.copy(robot)  # shares the model, kinematics and IK seed tables
    use_bodies(view, bodies)
    view.disabled_collision_pairs = disabled
    view.attached = tuple(attached)
    return view

"""Convex link geometry: convex bodies, their reduced hulls and bounding spheres; mesh loading.

Each convex collision body of a robot (a link's hull, or one of its convex pieces: see
:mod:`armopt.collision.robot_geometry`) is a :class:`ConvexGeometry` in its link's frame. For the
swept-volume distance the optimizer evaluates every iteration, a body also carries a *reduced hull*: at most 16 of its hull's vertices, rounded by
a radius ``reduced_margin`` [m] so that it still contains the full hull. Two poses of a reduced hull
(32 points) are small enough for coal's brute-force support function, so the swept hull needs no
convex-hull construction at run time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from armopt.errors import RobotModelError

#: Vertices kept in a reduced hull (two poses of it must stay within coal's 32-point linear support).
REDUCED_HULL_VERTICES = 16
#: Sides of the polygon that stands for a circle (cylinders, capsules, spheres), circumscribed.
CIRCLE_SEGMENTS = 24


@dataclass(frozen=True)
class ConvexGeometry:
    """A convex body given by its hull in a local frame.

    Attributes:
        vertices: (m, 3) hull vertices [m].
        faces: (f, 3) triangles of the hull, indices into ``vertices``.
        reduced_vertices: (≤16, 3) subset of ``vertices``.
        reduced_margin: radius [m] by which the reduced hull is rounded so that it contains the hull.
        center: (3,) bounding-sphere centre [m]; radius: its radius [m].
        sphere_centers, sphere_radii: (3, 3) and (3,): spheres whose union contains the hull, one per
            slab of the hull cut across its longest principal axis (a tighter broad phase).
    """

    vertices: np.ndarray
    faces: np.ndarray
    reduced_vertices: np.ndarray
    reduced_margin: float
    center: np.ndarray
    radius: float
    sphere_centers: np.ndarray
    sphere_radii: np.ndarray

    @staticmethod
    def from_points(points: np.ndarray) -> ConvexGeometry:
        points = np.asarray(points, dtype=float)
        try:
            hull = ConvexHull(points)
        except Exception as exc:  # qhull raises its own error type for flat/degenerate sets
            raise RobotModelError(f"cannot build a convex hull of {len(points)} points: {exc}") from exc
        vertices = points[hull.vertices]
        remap = {int(v): i for i, v in enumerate(hull.vertices)}
        faces = np.array([[remap[int(i)] for i in simplex] for simplex in hull.simplices], dtype=np.int64)
        reduced, margin = _reduce_hull(vertices)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        center = (lo + hi) / 2.0
        radius = float(np.max(np.linalg.norm(vertices - center, axis=1)))
        centers, radii = _slab_spheres(vertices, faces)
        return ConvexGeometry(vertices, faces, reduced, margin, center, radius, centers, radii)

    def coal_convex(self) -> coal.Convex:
        """The exact hull as a coal shape (in the local frame), built once per geometry (~0.5 ms
        for a mesh link) and shared by every checker: distance queries only read it."""
        shape = self.__dict__.get("_coal")
        if shape is None:
            try:
                shape = coal_convex(self.vertices, self.faces)
            except RobotModelError:
                # coal refuses hulls of very detailed meshes (a vertex of > 255 neighbours, as in
                # Tiago Pro's links): the reduced hull rounded by its margin contains the hull, so
                # it is a conservative stand-in (distances shrink by at most the margin).
                red = self.reduced_vertices
                hull = ConvexHull(red)
                faces = [s if np.dot(np.cross(red[s[1]] - red[s[0]], red[s[2]] - red[s[0]]), e[:3]) > 0 else s[::-1]
                         for s, e in zip(hull.simplices, hull.equations)]  # fmt: skip
                shape = coal_convex(red, faces)
                shape.setSweptSphereRadius(float(self.reduced_margin))
            object.__setattr__(self, "_coal", shape)
        return shape


def coal_box(size) -> coal.Convex:
    """A box of full side lengths ``size`` [m], centred, as a coal Convex — never a ``coal.Box``.

    Measured with coal 3.0: one penetrating distance query on a ``coal.Box`` (against a box or a
    convex) changes coal's process-wide state, so every later query involving a box answers
    differently in its last bits, and a plan's SQP then takes another path (up to 0.46 rad on the
    Panda dev problems). Convex–convex queries leave no such trace, so boxes are convex here and
    the same request gives the same waypoints whatever the process computed before.
    """
    hx, hy, hz = (0.5 * float(v) for v in size)
    corners = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return coal_convex(corners, _BOX_FACES)


# The 12 outward triangles of the corners above (index = 4·(x>0) + 2·(y>0) + (z>0)).
_BOX_FACES = [
    (0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
    (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3),
]  # fmt: skip


def coal_convex(vertices: np.ndarray, faces: np.ndarray | Sequence[Sequence[int]]) -> coal.Convex:
    """A convex polytope as a coal shape.

    Raises:
        RobotModelError: coal refuses the polytope (e.g. a hull of a detailed mesh with a vertex of
            over 255 neighbours: "Too many neighbors"), saying how many vertices and faces it has.
    """
    pts = coal.StdVec_Vec3s()
    pts.extend(list(np.asarray(vertices, dtype=float)))
    tris = coal.StdVec_Triangle()
    for a, b, c in faces:
        tris.append(coal.Triangle(int(a), int(b), int(c)))
    try:
        return coal.Convex(pts, tris)
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[-1][:200]
        raise RobotModelError(
            f"coal cannot build a convex body of {len(pts)} vertices and {len(tris)} faces ({reason}); "
            "simplify the link's collision mesh (fewer, larger triangles) and load the robot again"
        ) from None


SLAB_SPHERES = 3


def _slab_spheres(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut the hull into convex slabs across its principal axis; each slab's vertex bounding sphere
    contains the slab (a sphere is convex), so together they contain the hull."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    centered = vertices - vertices.mean(axis=0)
    axis = np.linalg.svd(centered, full_matrices=False)[2][0]
    proj = vertices @ axis
    cuts = np.linspace(proj.min(), proj.max(), SLAB_SPHERES + 1)
    centers, radii = [], []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        slab = mesh
        try:
            slab = trimesh.intersections.slice_mesh_plane(slab, axis, axis * lo, cap=True)
            slab = trimesh.intersections.slice_mesh_plane(slab, -axis, axis * hi, cap=True)
            pts = np.asarray(slab.vertices)
        except Exception:
            pts = np.empty((0, 3))
        if len(pts) == 0:  # slicing failed: fall back to the whole hull
            pts = vertices
        c = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
        centers.append(c)
        radii.append(float(np.max(np.linalg.norm(pts - c, axis=1))) + 1e-9)
    return np.array(centers), np.array(radii)


def _point_polytope_distance(points: np.ndarray, poly: coal.Convex) -> np.ndarray:
    """Euclidean distance from each point to a convex polytope (0 inside)."""
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    probe = coal.Sphere(1e-9)
    identity = coal.Transform3s()
    out = np.empty(len(points))
    for i, p in enumerate(points):
        res.clear()
        out[i] = max(0.0, coal.distance(poly, identity, probe, coal.Transform3s(np.eye(3), p), req, res))
    return out


def _reduce_hull(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Greedy farthest-vertex subset of at most 16 hull vertices and the margin that covers the rest."""
    if len(vertices) <= REDUCED_HULL_VERTICES:
        return vertices.copy(), 0.0
    chosen: list[int] = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            i = int(np.argmax(sign * vertices[:, axis]))
            if i not in chosen:
                chosen.append(i)
    gaps = np.zeros(len(vertices))
    while True:
        try:
            sub = ConvexHull(vertices[chosen])
            poly = coal_convex(vertices[chosen], sub.simplices)
            gaps = _point_polytope_distance(vertices, poly)
        except Exception:  # fewer than 4 non-coplanar points yet: fall back to distance to the chosen set
            gaps = np.min(np.linalg.norm(vertices[:, None] - vertices[chosen][None], axis=2), axis=1)
        if len(chosen) >= REDUCED_HULL_VERTICES:
            break
        chosen.append(int(np.argmax(gaps)))
    return vertices[chosen].copy(), float(gaps.max()) + 1e-6


# --------------------------------------------------------------------------------------------- #
# URDF collision elements -> points in the link frame
# --------------------------------------------------------------------------------------------- #


def circle_polygon(radius: float, segments: int = CIRCLE_SEGMENTS) -> np.ndarray:
    """(segments, 2) vertices of a polygon circumscribing a circle of ``radius``."""
    ang = np.arange(segments) * 2 * np.pi / segments
    r = radius / np.cos(np.pi / segments)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


def primitive_points(kind: str, *, size=None, radius=None, length=None) -> np.ndarray:
    """Vertices of a polytope that contains the primitive (box exact; round shapes circumscribed)."""
    if kind == "box":
        h = np.asarray(size, dtype=float) / 2.0
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    if kind == "cylinder":
        ring = circle_polygon(radius)
        return np.vstack([np.c_[ring, np.full(len(ring), z)] for z in (-length / 2.0, length / 2.0)])
    if kind in ("sphere", "capsule"):
        half = 0.0 if kind == "sphere" else length / 2.0
        sphere = trimesh.creation.icosphere(subdivisions=2)
        inradius = float(np.min(np.abs(np.einsum("ij,ij->i", sphere.face_normals, sphere.triangles[:, 0]))))
        pts = sphere.vertices * (radius / inradius)
        if half == 0.0:
            return pts
        return np.vstack([pts + [0, 0, half], pts - [0, 0, half]])
    raise RobotModelError(f"unsupported collision primitive {kind!r}")


def load_mesh(path: Path) -> trimesh.Trimesh:
    """Load an STL/OBJ/DAE (anything trimesh reads) as one triangle mesh."""
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise RobotModelError(f"cannot read mesh {path}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) < 4:
        raise RobotModelError(f"mesh {path} holds no triangles")
    return mesh

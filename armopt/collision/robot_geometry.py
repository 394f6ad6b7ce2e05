"""A robot's link collision geometry: convex pieces that contain each link's mesh, and the exact mesh.

Every link with collision elements becomes one or more convex *bodies* for the checker and the
optimizer (GJK/EPA on convex pieces is what keeps them fast), plus its exact geometry (triangle
meshes as coal BVH models, primitives as coal primitives) for the yes/no verdicts.

* A link whose single convex hull lies within :data:`DECOMPOSE_EXCESS` of its mesh keeps that hull
  (most of the Panda). Otherwise each of its collision elements gets its own hull, and a mesh element
  whose hull is still too far from it is split by CoACD (approximate convex decomposition, Wei et al.,
  SIGGRAPH 2022) into convex pieces.
* Pieces *contain* the mesh's surface by construction: the mesh is subdivided into small triangles,
  each triangle is given to the CoACD part nearest to it and each piece is the hull of its part and
  its triangles. So the pieces never miss a contact of the mesh; what they add is the *excess*.
* The excess of a link (:attr:`LinkGeometry.excess`) is the one-sided Hausdorff distance from its
  pieces to its mesh [m]: the largest distance from a point on the boundary of the union of pieces
  to the mesh surface, estimated on surface samples.
* Everything is computed once and cached on disk (``$ARMOPT_CACHE_DIR``, default
  ``~/.cache/armopt``), one file per link keyed by the content of its meshes, its primitives and
  origins and the parameters here; every process on the machine shares the cache.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

import coal
import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from armopt.collision.geometry import ConvexGeometry, coal_box, load_mesh, primitive_points
from armopt.errors import InvalidInputError, RobotModelError
from armopt.kernels import collision as ck

if TYPE_CHECKING:
    from armopt.robot import Robot

logger = logging.getLogger(__name__)

#: A link keeps one convex hull when the hull is within this distance of its mesh [m]; farther,
#: it is decomposed. Measured on the dev problems (panda/ur5/fetch ``*_dev``, ``benchmarks/geometry.py``):
#: at 20 mm the UR5's upper arm and forearm (37, 38 mm) are decomposed, which leaves 2 of its 140
#: dev starts/goals with a piece contact (≤ 0.5 mm, forearm–wrist_2; the exact meshes clear them),
#: and the Panda keeps one hull per link. At 15 mm ``panda_link6`` (18.5 mm) is decomposed too,
#: and the optimizer then needs a median 62 QPs instead of 18 on ``table_under_pick`` (+33 % plan
#: time over the Panda dev set, against a budget of 10 %).
DECOMPOSE_EXCESS = 0.020  # [m]
#: CoACD parameters (DESIGN.md quirks: its defaults took 149 s on a 43 k-face mesh). CoACD's
#: concavity threshold is relative to the mesh's bounding-box diagonal; it is set per mesh to
#: ``DECOMPOSE_EXCESS`` / diagonal, clipped to [``COACD_THRESHOLD_MIN``, ``COACD_PARAMS["threshold"]``].
COACD_THRESHOLD_MIN = 0.02
COACD_PARAMS = {
    "threshold": 0.1,
    "preprocess_resolution": 20,
    "resolution": 500,
    "mcts_iterations": 20,
    "mcts_max_depth": 2,
    "mcts_nodes": 10,
    "seed": 0,
}
#: Triangles are subdivided to at most this fraction of the element's size before being assigned to
#: pieces, so that a piece grown by its triangles stays close to its CoACD part.
_SUBDIVIDE_FRACTION = 0.05
#: Surface samples for the excess estimate (per link), and the tolerance [m] below which a sample on
#: one piece counts as inside (or on) another, i.e. not on the boundary of the union.
_EXCESS_SAMPLES = 4000
_INSIDE_TOL = 5e-4  # [m]
_CACHE_VERSION = "geometry-v3"


def cache_dir() -> Path:
    """Where processed link geometry is kept: ``$ARMOPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/armopt``
    or ``~/.cache/armopt``."""
    root = os.environ.get("ARMOPT_CACHE_DIR")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "armopt"


#: Counts of the expensive steps in this process (tests read them to see cache hits).
stats = {"decompositions": 0, "links_built": 0, "links_cached": 0}


@dataclass
class ExactGeometry:
    """A link's collision elements exactly, in the link frame, for the yes/no verdicts.

    Attributes:
        mesh_vertices, mesh_faces: all mesh elements as one triangle mesh [m] (may be empty).
        primitives: ``(kind, params, T_link_element)`` with kind in box/cylinder/sphere, params (3,):
            box full sizes, or radius and length [m].
    """

    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray
    primitives: list[tuple[str, np.ndarray, np.ndarray]]
    _shapes: list | None = field(default=None, repr=False)

    def shapes(self) -> list[tuple[object, np.ndarray]]:
        """coal shapes with their placement in the link frame (built on first use: a BVH takes ~1 ms
        per thousand triangles, and most links never need one)."""
        if self._shapes is None:
            out = []
            if len(self.mesh_faces):
                bvh = coal.BVHModelOBBRSS()
                bvh.beginModel(len(self.mesh_faces), len(self.mesh_vertices))
                bvh.addVertices(np.ascontiguousarray(self.mesh_vertices, dtype=float))
                bvh.addTriangles(np.ascontiguousarray(self.mesh_faces, dtype=np.int64))
                bvh.endModel()
                out.append((bvh, np.eye(4)))
            for kind, p, T in self.primitives:
                if kind == "box":
                    shape = coal_box(p)  # not a coal.Box: see armopt.collision.geometry.coal_box
                elif kind == "cylinder":
                    shape = coal.Cylinder(float(p[0]), float(p[1]))
                else:
                    shape = coal.Sphere(float(p[0]))
                out.append((shape, T))
            self._shapes = out
        return self._shapes

    def reference_point(self) -> np.ndarray:
        """A point of the link's geometry (link frame) [m], for the inside-the-other-body test."""
        if len(self.mesh_vertices):
            return self.mesh_vertices[0]
        return self.primitives[0][2][:3, 3]

    def contains_point(self, p_link: np.ndarray) -> bool:
        """True if the point (link frame) [m] is inside the link's solid: inside a primitive, or
        where the mesh's generalized winding number is at least 1/2 (Jacobson et al. 2013), which
        also holds for meshes with small holes. Surface tests (BVH collide) cannot see an object
        wholly inside a link; this can."""
        for kind, prm, T in self.primitives:
            x = T[:3, :3].T @ (p_link - T[:3, 3])
            if kind == "box" and np.all(np.abs(x) <= prm / 2.0):
                return True
            if kind == "cylinder" and np.hypot(x[0], x[1]) <= prm[0] and abs(x[2]) <= prm[1] / 2.0:
                return True
            if kind == "sphere" and np.linalg.norm(x) <= prm[0]:
                return True
        if not len(self.mesh_faces):
            return False
        return abs(winding_number(self.mesh_vertices, self.mesh_faces, p_link)) >= 0.5


def winding_number(vertices: np.ndarray, faces: np.ndarray, p: np.ndarray) -> float:
    """Generalized winding number of a triangle mesh at point p: the sum of the triangles' signed
    solid angles over 4π (Van Oosterom and Strackee's formula); 1 inside a closed outward mesh, 0 outside
    (compiled: :func:`armopt.kernels.collision.winding_number`).

    .. math:: w(p) = \\frac{1}{4\\pi} \\sum_f 2 \\operatorname{atan2}(a \\cdot (b \\times c),\\;
        |a||b||c| + (a \\cdot b)|c| + (b \\cdot c)|a| + (c \\cdot a)|b|)
    """
    V, F = np.ascontiguousarray(vertices, dtype=float), np.ascontiguousarray(faces, dtype=np.int64)
    return float(ck.winding_number(V, F, np.ascontiguousarray(p, dtype=float)))


@dataclass(frozen=True)
class LinkCollision:
    """One convex collision body: a piece of a link, in the link frame, and where the link is attached.

    Attributes:
        link: the URDF link the body belongs to (contacts report this name).
        geometry: the convex piece.
        frame_id: pinocchio frame of the link in the reduced model.
        joint: index of the group joint the link moves with (-1: fixed to the world).
        piece: index of this piece among the link's pieces.
        exact: the link's exact geometry (shared by its pieces).
    """

    link: str
    geometry: ConvexGeometry
    frame_id: int
    joint: int
    piece: int = 0
    exact: ExactGeometry | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class LinkGeometry:
    """A link's processed collision geometry.

    Attributes:
        link: the link name.
        pieces: its convex pieces (one: the link's hull).
        excess: one-sided Hausdorff distance from the pieces to the link's mesh [m].
        hull_excess: the same for the single convex hull of the link [m].
        decomposed: True when the link has more than its hull.
        exact: the exact geometry.
        build_time: seconds it took to build (also when read from the cache) [s].
    """

    link: str
    pieces: list[ConvexGeometry]
    excess: float
    hull_excess: float
    decomposed: bool
    exact: ExactGeometry
    build_time: float = 0.0


# --------------------------------------------------------------------------------------------- #
# Building
# --------------------------------------------------------------------------------------------- #


@dataclass
class _Element:
    kind: str  # mesh, box, cylinder, sphere
    T: np.ndarray  # (4, 4) element origin in the link frame
    params: np.ndarray  # primitive parameters (3,)
    path: Path | None = None
    scale: np.ndarray | None = None
    digest: str = ""

    def mesh_file(self) -> tuple[Path, np.ndarray]:
        """(path, scale) of a mesh element.

        Raises:
            RobotModelError: the element is a primitive, which has no mesh file (a bug in the caller).
        """
        if self.path is None or self.scale is None:
            raise RobotModelError(f"a {self.kind} collision element has no mesh file; only mesh elements do")
        return self.path, self.scale


def _elements(robot: Robot, link) -> list[_Element]:
    out = []
    for col in link.collisions:
        g = col.geometry
        T = np.asarray(col.origin, dtype=float) if col.origin is not None else np.eye(4)
        if g.box is not None:
            out.append(_Element("box", T, np.asarray(g.box.size, dtype=float)))
        elif g.cylinder is not None:
            out.append(_Element("cylinder", T, np.array([g.cylinder.radius, g.cylinder.length, 0.0])))
        elif g.sphere is not None:
            out.append(_Element("sphere", T, np.array([g.sphere.radius, 0.0, 0.0])))
        elif g.mesh is not None:
            path = robot.mesh_resolver.resolve(g.mesh.filename)
            scale = np.broadcast_to(np.asarray(g.mesh.scale if g.mesh.scale is not None else 1.0, dtype=float), (3,)).copy()
            out.append(_Element("mesh", T, np.zeros(3), path, scale, _file_digest(path)))
        else:
            logger.warning("link %s has a collision element with no geometry armopt reads; ignored", link.name)
    return out


_DIGESTS: dict[tuple, str] = {}


def _file_digest(path: Path) -> str:
    """Content hash of a mesh file (memoized per process by path, size and modification time)."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    digest = _DIGESTS.get(key)
    if digest is None:
        digest = _DIGESTS[key] = hashlib.blake2b(path.read_bytes(), digest_size=16).hexdigest()
    return digest


def _link_key(elements: list[_Element]) -> str:
    h = hashlib.blake2b(digest_size=20)
    h.update(repr((_CACHE_VERSION, DECOMPOSE_EXCESS, COACD_THRESHOLD_MIN, sorted(COACD_PARAMS.items()), _SUBDIVIDE_FRACTION)).encode())
    for e in elements:
        h.update(e.kind.encode())
        h.update(np.round(e.T, 12).tobytes())
        h.update(np.round(e.params, 12).tobytes())
        if e.kind == "mesh":
            h.update(e.digest.encode())
            h.update(np.round(e.mesh_file()[1], 12).tobytes())
    return h.hexdigest()


def _transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def _element_mesh(e: _Element) -> trimesh.Trimesh:
    """The element's surface in the link frame (primitives finely tessellated, for the excess)."""
    if e.kind == "mesh":
        path, scale = e.mesh_file()
        m = load_mesh(path)
        V, F = np.asarray(m.vertices) * scale, np.asarray(m.faces)
    elif e.kind == "box":
        b = trimesh.creation.box(e.params)
        V, F = b.vertices, b.faces
    elif e.kind == "cylinder":
        c = trimesh.creation.cylinder(radius=e.params[0], height=e.params[1], sections=64)
        V, F = c.vertices, c.faces
    else:
        s = trimesh.creation.icosphere(subdivisions=3, radius=e.params[0])
        V, F = s.vertices, s.faces
    return trimesh.Trimesh(_transform(np.asarray(V, dtype=float), e.T), np.asarray(F), process=False)


def _joined(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """The meshes as one (trimesh annotates concatenate() as returning any Geometry; meshes give a mesh)."""
    return cast(trimesh.Trimesh, trimesh.util.concatenate(meshes)) if len(meshes) > 1 else meshes[0]


def _element_points(e: _Element, mesh: trimesh.Trimesh) -> np.ndarray:
    """Points whose hull contains the element (round primitives circumscribed)."""
    if e.kind == "mesh":
        return np.asarray(mesh.vertices)
    if e.kind == "box":
        local = primitive_points("box", size=e.params)
    elif e.kind == "cylinder":
        local = primitive_points("cylinder", radius=e.params[0], length=e.params[1])
    else:
        local = primitive_points("sphere", radius=e.params[0])
    return _transform(local, e.T)


def _hull(points: np.ndarray) -> ConvexHull:
    try:
        return ConvexHull(points)
    except Exception as exc:  # qhull's own error type for flat/degenerate sets
        raise RobotModelError(f"cannot build a convex hull of {len(points)} points: {exc}") from exc


def excess(pieces: list[np.ndarray], surface: trimesh.Trimesh, seed: int = 0) -> float:
    """One-sided Hausdorff distance [m] from the union of convex pieces (each given by points whose
    hull it is) to ``surface``: the largest distance to the surface from a point on the boundary of
    the union, over surface samples of every piece (a sample inside or on another piece is not on the
    boundary). Exact up to sampling: an estimate from below of the true value by at most about the
    sample spacing."""
    hulls = [_hull(P) for P in pieces]
    meshes = [trimesh.Trimesh(h.points[h.vertices], _remap(h), process=False) for h in hulls]
    areas = np.array([m.area for m in meshes])
    counts = np.maximum(50, np.round(_EXCESS_SAMPLES * areas / max(areas.sum(), 1e-12))).astype(int)
    best = 0.0
    for i, (m, k) in enumerate(zip(meshes, counts)):
        pts, _ = trimesh.sample.sample_surface(m, int(k), seed=seed + i)
        pts = np.vstack([pts, m.vertices])
        keep = np.ones(len(pts), dtype=bool)
        for j, h in enumerate(hulls):
            if j != i:
                keep &= np.max(pts @ h.equations[:, :3].T + h.equations[:, 3], axis=1) > _INSIDE_TOL
        if keep.any():
            _, d, _ = trimesh.proximity.closest_point(surface, pts[keep])
            best = max(best, float(d.max()))
    return best


def _remap(h: ConvexHull) -> np.ndarray:
    remap = np.full(len(h.points), -1, dtype=np.int64)
    remap[h.vertices] = np.arange(len(h.vertices))
    return remap[h.simplices]


def decompose(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """Convex pieces (each as the points it is the hull of) whose union contains ``mesh``'s surface.

    CoACD splits the mesh into near-convex parts; the mesh, subdivided into triangles of at most
    ``_SUBDIVIDE_FRACTION`` of its size, then gives each triangle to the part nearest to it
    (by the largest halfspace violation of its centroid), and each piece is the hull of its part's
    points and its triangles' vertices. A triangle inside a convex piece has its three vertices in it,
    so every triangle of the mesh lies in some piece.
    """
    try:
        import coacd
    except ImportError as exc:  # a declared dependency, but a trimmed install may lack it
        raise RobotModelError(f"link mesh is concave and needs a convex decomposition: pip install coacd ({exc})") from exc
    coacd.set_log_level("error")
    stats["decompositions"] += 1
    diagonal = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    params = dict(COACD_PARAMS)
    params["threshold"] = float(np.clip(DECOMPOSE_EXCESS / max(diagonal, 1e-9), COACD_THRESHOLD_MIN, COACD_PARAMS["threshold"]))
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)), **params)
    part_pts = [np.asarray(v, dtype=float) for v, _ in parts if len(v) >= 4]
    hulls = []
    for P in part_pts:
        try:
            hulls.append(ConvexHull(P))
        except Exception:  # a flat part: its points are kept with the nearest full part below
            continue
    if len(hulls) <= 1:
        return [np.asarray(mesh.vertices)]
    size = float(np.max(np.ptp(mesh.vertices, axis=0)))
    V, F = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=_SUBDIVIDE_FRACTION * size)
    centroid = V[F].mean(axis=1)
    viol = np.stack([np.max(centroid @ h.equations[:, :3].T + h.equations[:, 3], axis=1) for h in hulls], axis=1)
    owner = np.argmin(viol, axis=1)
    pieces = []
    for i, h in enumerate(hulls):
        own = V[F[owner == i]].reshape(-1, 3)
        pieces.append(np.vstack([h.points[h.vertices], own]))
    return pieces


def build_link_geometry(robot: Robot, link) -> LinkGeometry | None:
    """The link's pieces, excess and exact geometry, from the disk cache or built (and cached)."""
    elements = _elements(robot, link)
    if not elements:
        return None
    key = _link_key(elements)
    path = cache_dir() / _CACHE_VERSION / f"{key}.bin"
    cached = _read_cache(path, link.name)
    if cached is not None:
        stats["links_cached"] += 1
        return cached
    t0 = time.perf_counter()
    meshes = [_element_mesh(e) for e in elements]
    points = [_element_points(e, m) for e, m in zip(elements, meshes)]
    surface = _joined(meshes)
    hull_excess = excess([np.vstack(points)], surface)
    pieces = [np.vstack(points)]
    if hull_excess > DECOMPOSE_EXCESS:
        pieces = []
        for e, m, P in zip(elements, meshes, points):
            if e.kind == "mesh" and excess([P], m) > DECOMPOSE_EXCESS:
                pieces.extend(decompose(m))
            else:
                pieces.append(P)
    link_excess = hull_excess if len(pieces) == 1 else excess(pieces, surface)
    if link_excess >= hull_excess:  # the decomposition did not help: one hull is as good and cheaper
        pieces, link_excess = [np.vstack(points)], hull_excess
    geoms = [ConvexGeometry.from_points(P) for P in pieces]
    mesh_parts = [m for e, m in zip(elements, meshes) if e.kind == "mesh"]
    if mesh_parts:
        joined = _joined(mesh_parts)
        mv, mf = np.asarray(joined.vertices, dtype=float), np.asarray(joined.faces, dtype=np.int64)
    else:
        mv, mf = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    prims = [(e.kind, e.params.copy(), e.T.copy()) for e in elements if e.kind != "mesh"]
    exact = ExactGeometry(mv, mf, prims)
    out = LinkGeometry(link.name, geoms, float(link_excess), float(hull_excess), len(geoms) > 1, exact, time.perf_counter() - t0)
    stats["links_built"] += 1
    _write_cache(path, out)
    if out.decomposed:
        logger.info(
            "link %s: %d convex pieces, excess %.1f mm (one hull: %.1f mm), built in %.1f s",
            link.name,
            len(geoms),
            1e3 * out.excess,
            1e3 * out.hull_excess,
            out.build_time,
        )
    return out


def _write_cache(path: Path, g: LinkGeometry) -> None:
    """One file per link, a dozen arrays whatever its number of pieces (each array costs a zip member
    read at load): the pieces' vertices, faces and reduced hulls concatenated, with their counts."""
    pieces = g.pieces
    arrays = {
        "meta": np.array([g.excess, g.hull_excess, len(pieces), g.build_time]),
        "mesh_vertices": g.exact.mesh_vertices,
        "mesh_faces": g.exact.mesh_faces,
        "prim_kind": np.array([_PRIMITIVES.index(k) for k, _, _ in g.exact.primitives], dtype=np.int64),
        "prim_params": np.array([p for _, p, _ in g.exact.primitives]).reshape(-1, 3),
        "prim_T": np.array([T for _, _, T in g.exact.primitives]).reshape(-1, 4, 4),
        "counts": np.array([[len(p.vertices), len(p.faces), len(p.reduced_vertices)] for p in pieces], dtype=np.int64),
        "vertices": np.vstack([p.vertices for p in pieces]),
        "faces": np.vstack([p.faces for p in pieces]),
        "reduced": np.vstack([p.reduced_vertices for p in pieces]),
        "spheres": np.array([[*p.center, p.radius, p.reduced_margin] for p in pieces]),
        "sphere_centers": np.array([p.sphere_centers for p in pieces]),
        "sphere_radii": np.array([p.sphere_radii for p in pieces]),
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(_pack(arrays))
        os.replace(tmp, path)  # atomic: another process reads the old file or the whole new one
    except OSError as exc:
        logger.warning("cannot write the geometry cache %s (%s); the link will be rebuilt next time", path, exc)


_PRIMITIVES = ("box", "cylinder", "sphere")
_MAGIC = b"ARMOPTG1"


def _pack(arrays: dict[str, np.ndarray]) -> bytes:
    """Arrays as one blob: a magic, a JSON header (name, dtype, shape, offset) and the raw data. Read
    back with one file read and zero-copy views (``np.load`` of an ``.npz`` spends ~1 ms per array in
    zipfile; this is safe to read from a shared directory, unlike a pickle)."""
    header, chunks, offset = [], [], 0
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        header.append([name, a.dtype.str, list(a.shape), offset])
        chunks.append(a.tobytes())
        offset += a.nbytes
    head = json.dumps(header).encode()
    return _MAGIC + len(head).to_bytes(8, "little") + head + b"".join(chunks)


def _unpack(blob: bytes) -> dict[str, np.ndarray]:
    if blob[:8] != _MAGIC:
        raise ValueError("not an armopt geometry cache file")
    n = int.from_bytes(blob[8:16], "little")
    base = 16 + n
    out = {}
    for name, dtype, shape, offset in json.loads(blob[16:base]):
        dt = np.dtype(dtype)
        count = int(np.prod(shape))
        out[name] = np.frombuffer(blob, dtype=dt, count=count, offset=base + offset).reshape(shape)
    return out


def _read_cache(path: Path, link: str) -> LinkGeometry | None:
    try:
        data = _unpack(path.read_bytes())
        excess_, hull_excess, n, build_time = data["meta"]
        counts = data["counts"]
        ends = np.cumsum(counts, axis=0)
        pieces = []
        for i in range(int(n)):
            (v0, f0, r0), (v1, f1, r1) = (ends[i] - counts[i]), ends[i]
            c = data["spheres"][i]
            pieces.append(
                ConvexGeometry(
                    data["vertices"][v0:v1],
                    data["faces"][f0:f1],
                    data["reduced"][r0:r1],
                    float(c[4]),
                    c[:3].copy(),
                    float(c[3]),
                    data["sphere_centers"][i],
                    data["sphere_radii"][i],
                )
            )
        prims = [(_PRIMITIVES[int(k)], p, T) for k, p, T in zip(data["prim_kind"], data["prim_params"], data["prim_T"])]
        exact = ExactGeometry(data["mesh_vertices"], data["mesh_faces"], prims)
    except FileNotFoundError:
        return None
    except Exception as exc:  # a truncated or foreign file: rebuild it
        logger.warning("ignoring unreadable geometry cache %s: %s", path, exc)
        return None
    return LinkGeometry(link, pieces, float(excess_), float(hull_excess), len(pieces) > 1, exact, float(build_time))


# Per robot, built once: its links' geometry, and the bodies the checker uses (the links' pieces,
# or a view's own, see :func:`use_bodies`). Weak keys: a robot's geometry goes with it.
_LINKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_BODIES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def link_geometry(robot: Robot) -> list[LinkGeometry]:
    """Processed geometry of every link of ``robot`` that has collision elements, in URDF order
    (built on first use from the disk cache, then kept with the robot).

    A link the planning group moves that has a ``<visual>`` but no ``<collision>`` element (SO-100's
    gripper and jaw, the z1's link01 and link05 as example-robot-data ships them) collides with
    nothing: said once, as a warning, when the geometry is built (:func:`visual_only_links`)."""
    out = _LINKS.get(robot)
    if out is None:
        out = _LINKS[robot] = [g for g in (build_link_geometry(robot, link) for link in robot.urdf.links) if g is not None]
        moving = visual_only_links(robot, moving=True)
        if moving:
            logger.warning(
                "robot %s: links %s have visual geometry but no <collision> element, so they are never checked for "
                "collisions and may pass through obstacles and the robot; give them <collision> elements (their visual meshes, "
                "or primitives around them) to have them checked",
                robot.name,
                ", ".join(moving),
            )
    return out


def visual_only_links(robot: Robot, moving: bool = False) -> list[str]:
    """The links of ``robot`` with ``<visual>`` but no ``<collision>`` elements (which armopt never
    checks), in URDF order; with ``moving``, only those that a joint of the planning group moves."""
    out = []
    for link in robot.urdf.links:
        if link.visuals and not link.collisions:
            if not moving or int(robot.chain.frame_joint[robot.frame_id(link.name)]) >= 0:
                out.append(link.name)
    return out


def collision_bodies(robot: Robot) -> tuple[LinkCollision, ...]:
    """The convex collision bodies of ``robot``: one :class:`LinkCollision` per piece of every link
    (:func:`link_geometry`), or those given to :func:`use_bodies`."""
    out = _BODIES.get(robot)
    if out is None:
        bodies = []
        for g in link_geometry(robot):
            fid = robot.frame_id(g.link)
            joint = int(robot.chain.frame_joint[fid])
            for i, piece in enumerate(g.pieces):
                bodies.append(LinkCollision(g.link, piece, fid, joint, i, g.exact))
        out = _BODIES[robot] = tuple(bodies)
    return out


def use_bodies(robot: Robot, bodies) -> None:
    """Make ``bodies`` (:class:`LinkCollision` list) the collision bodies of ``robot`` (a view of a
    robot with attached objects or padded links, :func:`armopt.attached.robot_with`)."""
    bodies = tuple(bodies)
    if not all(isinstance(b, LinkCollision) for b in bodies):
        raise InvalidInputError("bodies must be armopt.collision.LinkCollision objects")
    _BODIES[robot] = bodies

"""Link collision geometry that agrees with the meshes: convex decomposition, disk cache, exact verdicts."""

from __future__ import annotations

from pathlib import Path

import coal
import numpy as np
import pytest
import trimesh

import armopt
from armopt.collision import robot_geometry as rg
from armopt.collision.geometry import ConvexGeometry

BENCH = Path(__file__).resolve().parent.parent.parent / "shared" / "bench"
UR5_DIR = BENCH / "robots" / "ur5_mbm"

U_URDF = """<?xml version="1.0"?>
<robot name="u_arm">
  <link name="base"/>
  <link name="u_link">
    <collision><geometry><mesh filename="u.stl"/></geometry></collision>
  </link>
  <joint name="j" type="revolute">
    <parent link="base"/><child link="u_link"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
</robot>
"""
UNIT = 0.05  # [m] the U is 3 × 3 units in x–y, 1 unit deep in z; its slot is x in [1, 2], y in [1, 3]


def u_mesh() -> trimesh.Trimesh:
    """A closed U-shaped prism: the U polygon, triangulated by hand, extruded along z."""
    poly = np.array([(0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)], dtype=float) * UNIT
    tris = np.array([(0, 1, 4), (0, 4, 5), (1, 2, 3), (1, 3, 4), (0, 5, 6), (0, 6, 7)])
    mesh = trimesh.creation.extrude_triangulation(poly, tris, UNIT)
    assert mesh.is_watertight and mesh.volume > 0
    return mesh


def write_u_robot(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    u_mesh().export(folder / "u.stl")
    (folder / "u.urdf").write_text(U_URDF)
    return folder / "u.urdf"


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("ARMOPT_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def sphere_scene(center, radius=0.015) -> armopt.Scene:
    scene = armopt.Scene()
    scene.add_sphere("ball", radius, position=center)
    return scene


def test_u_link_decomposition_agrees_with_its_mesh_where_its_hull_does_not(tmp_path, cache):
    robot = armopt.Robot.from_urdf(write_u_robot(tmp_path / "u"))
    (g,) = rg.link_geometry(robot)
    assert g.decomposed and len(g.pieces) >= 3
    assert g.hull_excess > 0.024  # the hull closes the 50 mm wide slot: its middle is 25 mm from the mesh
    assert g.excess < rg.DECOMPOSE_EXCESS < g.hull_excess
    q = np.zeros(1)
    inside_slot = np.array([1.5, 2.2, 0.5]) * UNIT  # 10 mm from both arms, 35 mm above the bottom
    checker = armopt.CollisionChecker(robot, sphere_scene(inside_slot))
    hull = trimesh.Trimesh(*_vf(u_mesh().convex_hull))
    assert hull.contains([inside_slot])[0]  # the single hull calls it a collision ...
    assert len(checker.distances(q, 0.0)) == 0  # ... the pieces do not
    assert checker.min_distance(q) > 0.005
    assert not checker.in_collision(q)  # nor the exact mesh
    assert checker.exact_clearance(q, "u_link", "ball") == pytest.approx(0.01, abs=1e-6)
    assert checker.check_path(np.vstack([q, q])).collision_free
    # The same checker over one hull for the link (the old geometry), bodies replaced on the robot.
    pieces = rg.collision_bodies(robot)
    c = pieces[0]
    rg.use_bodies(robot, [rg.LinkCollision(c.link, ConvexGeometry.from_points(u_mesh().vertices), c.frame_id, c.joint)])
    hull_checker = armopt.CollisionChecker(robot, sphere_scene(inside_slot))
    assert hull_checker.in_collision(q) and hull_checker.min_distance(q) < -0.01
    rg.use_bodies(robot, pieces)
    assert not armopt.CollisionChecker(robot, sphere_scene(inside_slot)).in_collision(q)
    # A ball in an arm of the U collides on the pieces and on the mesh.
    in_arm = np.array([2.5, 2.0, 0.5]) * UNIT
    checker = armopt.CollisionChecker(robot, sphere_scene(in_arm, 0.005))
    assert checker.in_collision(q) and not checker.check_path(np.vstack([q, q])).collision_free
    assert checker.exact_clearance(q, "u_link", "ball") == 0.0  # wholly inside: no surface contact, still a collision


def _vf(m: trimesh.Trimesh):
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_geometry_cache_hit_does_not_decompose_again_and_follows_the_mesh_content(tmp_path, cache):
    urdf = write_u_robot(tmp_path / "u")
    before = dict(rg.stats)
    first = rg.link_geometry(armopt.Robot.from_urdf(urdf))[0]
    assert rg.stats["decompositions"] == before["decompositions"] + 1
    assert len(list(cache.rglob("*.bin"))) == 1
    second = rg.link_geometry(armopt.Robot.from_urdf(urdf))[0]
    assert rg.stats["decompositions"] == before["decompositions"] + 1  # read from disk
    assert rg.stats["links_cached"] == before["links_cached"] + 1
    assert len(second.pieces) == len(first.pieces) and second.excess == first.excess
    for a, b in zip(first.pieces, second.pieces):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.reduced_vertices, b.reduced_vertices)
    # The same mesh under another name is a hit; different content is not.
    other = tmp_path / "v"
    write_u_robot(other)
    assert rg.link_geometry(armopt.Robot.from_urdf(other / "u.urdf"))
    assert rg.stats["decompositions"] == before["decompositions"] + 1
    m = u_mesh()
    m.apply_scale(1.5)
    m.export(other / "u.stl")
    assert rg.link_geometry(armopt.Robot.from_urdf(other / "u.urdf"))
    assert rg.stats["decompositions"] == before["decompositions"] + 2


def test_an_unreadable_cache_file_is_rebuilt(tmp_path, cache):
    urdf = write_u_robot(tmp_path / "u")
    assert rg.link_geometry(armopt.Robot.from_urdf(urdf))
    (path,) = cache.rglob("*.bin")
    path.write_bytes(b"not a zip file")
    n = rg.stats["decompositions"]
    g = rg.link_geometry(armopt.Robot.from_urdf(urdf))[0]
    assert rg.stats["decompositions"] == n + 1 and g.decomposed


def test_winding_number_tells_inside_from_outside():
    m = u_mesh()
    V, F = _vf(m)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.02, 0.17, size=(300, 3))
    w = np.array([rg.winding_number(V, F, p) for p in pts])
    np.testing.assert_array_equal(np.abs(w) >= 0.5, m.contains(pts))


def need_ur5() -> None:
    if not (UR5_DIR / "ur5.urdf").is_file():
        pytest.skip(f"benchmark data not found at {BENCH}")


@pytest.fixture(scope="module")
def ur5() -> armopt.Robot:
    need_ur5()
    return armopt.load_robot(UR5_DIR / "ur5.urdf", UR5_DIR / "ur5.srdf", [UR5_DIR])


def test_ur5_dev_starts_and_goals_are_not_judged_in_collision(ur5):
    """Every start and goal of the UR5 dev set is free on the exact meshes (bench README); with one
    hull per link the folded-wrist goals read as forearm–wrist_2 collisions."""
    files = sorted((BENCH / "mbm" / "ur5_dev").glob("*/*.json"))
    assert len(files) == 70
    false = []
    for f in files:
        p = armopt.load_problem(f)
        checker = armopt.CollisionChecker(p.robot, p.scene)
        for what, q in (("start", p.start), ("goal", p.goal_joints)):
            if checker.in_collision(q) or not checker.check_path(np.vstack([q, q])).collision_free:
                false.append(f"{p.id} {what}")
    assert false == []
    forearm = next(g for g in rg.link_geometry(ur5) if g.link == "forearm_link")
    assert forearm.decomposed and forearm.excess < forearm.hull_excess


def _bvh(vertices: np.ndarray, faces: np.ndarray) -> coal.BVHModelOBBRSS:
    b = coal.BVHModelOBBRSS()
    b.beginModel(len(faces), len(vertices))
    b.addVertices(np.ascontiguousarray(vertices, dtype=float))
    b.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
    b.endModel()
    return b


def test_pieces_never_miss_a_mesh_collision(ur5):
    """Random UR5 configurations and boxes: wherever the exact meshes (read here with trimesh, on
    their own) collide, the checker's convex pieces report that very pair, and in_collision agrees."""
    meshes = {}
    for link in ur5.urdf.links:
        parts = []
        for col in link.collisions:
            if col.geometry.mesh is None:
                continue
            m = trimesh.load(str(ur5.mesh_resolver.resolve(col.geometry.mesh.filename)), force="mesh")
            T = col.origin if col.origin is not None else np.eye(4)
            m.apply_transform(T)
            parts.append(m)
        if parts:
            joined = trimesh.util.concatenate(parts)
            meshes[link.name] = _bvh(joined.vertices, joined.faces)
    rng = np.random.default_rng(7)
    scene = armopt.Scene()
    box = scene.add_box("box", [0.3, 0.3, 0.3], position=[0.4, 0.0, 0.3])
    checker = armopt.CollisionChecker(ur5, scene)
    assert len(checker.link_names) > len(set(checker.link_names))  # some links are several pieces
    assert all(a != b for a, b in checker.self_pairs)  # never a link's pieces against each other
    assert not {tuple(sorted(p)) for p in checker.self_pairs} & ur5.disabled_collision_pairs  # SRDF pairs by link name
    pairs = sorted(set(checker.self_pairs) | {(a, b) for b, a in checker.self_pairs})
    pairs = sorted({tuple(sorted(p)) for p in pairs})
    names = checker.link_names
    idx = {n: names.index(n) for n in set(names)}
    box_shape = coal.Box(0.3, 0.3, 0.3)
    hits = 0
    for q in ur5.random_configurations(150, rng):
        T = checker.link_poses(q[None])[0]
        tf = {n: coal.Transform3s(T[i, :3, :3], T[i, :3, 3]) for n, i in idx.items()}
        contacts = checker.distances(q, 0.0)
        found = {
            tuple(sorted((names[a], names[b] if s else "box"))) for a, b, s in zip(contacts.link, contacts.other, contacts.other_is_link)
        }
        exact = set()
        for a, b in pairs:
            if (
                a in meshes
                and b in meshes
                and coal.collide(meshes[a], tf[a], meshes[b], tf[b], coal.CollisionRequest(), coal.CollisionResult())
            ):
                exact.add((a, b))
        tf_box = coal.Transform3s(box.T_world_obstacle[:3, :3], box.T_world_obstacle[:3, 3])
        for a in meshes:
            if coal.collide(meshes[a], tf[a], box_shape, tf_box, coal.CollisionRequest(), coal.CollisionResult()):
                exact.add(tuple(sorted((a, "box"))))
        assert exact <= found, f"pieces miss {exact - found} at q={q.tolist()}"
        if exact:
            hits += 1
            assert checker.in_collision(q)
    assert hits >= 20  # the sample really exercises collisions

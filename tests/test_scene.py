import numpy as np
import pytest
import trimesh

import armopt


def test_add_remove_and_lookup():
    scene = armopt.Scene()
    scene.add_box("table", (1.0, 1.0, 0.05), (0.5, 0, -0.03))
    scene.add_sphere("ball", 0.1, (0.3, 0.2, 0.5))
    scene.add_cylinder("can", 0.03, 0.12, (0.4, -0.2, 0.1), (0.7071, 0.7071, 0, 0))
    scene.add_capsule("pole", 0.02, 0.5, (0.0, 0.5, 0.25))
    scene.add_mesh(
        "tetra",
        trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]),
        (1, 1, 1),
    )
    assert scene.names == ["table", "ball", "can", "pole", "tetra"] and len(scene) == 5
    assert scene["can"].shape is armopt.Shape.CYLINDER
    v = scene.version
    scene.remove("ball")
    assert "ball" not in scene and scene.version > v
    with pytest.raises(armopt.UnknownNameError, match="'table'"):
        scene.remove("ball")
    with pytest.raises(armopt.SceneError, match="exists already"):
        scene.add_sphere("table", 0.1)
    scene.add_sphere("table", 0.1, replace=True)
    assert scene["table"].shape is armopt.Shape.SPHERE


def test_bench_format_round_trip():
    obstacles = [
        {
            "name": "b",
            "shape": "box",
            "size": [0.7, 0.7, 0.04],
            "position": [0.744, -0.141, 0.18],
            "quaternion_wxyz": [0.9992, 0, 0, -0.04],
        },
        {
            "name": "c",
            "shape": "cylinder",
            "radius": 0.03,
            "length": 0.14,
            "position": [0.2, -1.0, 0.3],
            "quaternion_wxyz": [0.852, 0, 0, -0.523],
        },
        {"name": "s", "shape": "sphere", "radius": 0.05, "position": [0.5, 0.0, 0.5]},
        {"name": "m", "shape": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], "position": [0, 0, 0]},
    ]
    scene = armopt.Scene.from_obstacles(obstacles)
    again = armopt.Scene.from_obstacles(scene.to_obstacles())
    for a, b in zip(scene, again):
        assert a.name == b.name and a.shape == b.shape
        np.testing.assert_allclose(a.T_world_obstacle, b.T_world_obstacle, atol=1e-12)
    # Quaternions in the files are rounded: normalized, not rejected.
    np.testing.assert_allclose(np.linalg.det(scene["b"].T_world_obstacle[:3, :3]), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"name": "x", "shape": "cone", "position": [0, 0, 0]}, "shape must be one of"),
        ({"name": "x", "shape": ["box"], "size": [1, 1, 1]}, "shape must be one of"),
        ({"name": "x", "shape": "box", "position": [0, 0, 0]}, "needs size"),
        ({"name": "x", "shape": "box", "size": [1, -1, 1]}, "positive side lengths"),
        ({"name": "x", "shape": "sphere", "radius": float("nan")}, "finite number"),
        ({"name": "x", "shape": "sphere", "radius": 0.1, "position": [0, 0]}, "shape \\(3,\\)"),
        ({"name": "x", "shape": "sphere", "radius": 0.1, "position": [0, float("inf"), 0]}, "finite"),
        ({"name": "x", "shape": "box", "size": [1, "a", 1]}, "numeric"),
        ({"name": "x", "shape": "box", "size": [1, 1, float("nan")]}, "finite"),
        ({"name": "x", "shape": "box", "size": [[1, 1, 1]]}, "shape \\(3,\\)"),
        ({"name": "x", "shape": "box", "size": [1, 1, 1], "quaternion_wxyz": [1, 0, 0, None]}, "finite"),
        ({"name": "x", "shape": "box", "size": [1, 1, 1], "quaternion_wxyz": [0, 0, 0, 0]}, "unit quaternion"),
        ({"name": "x", "shape": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, "no volume"),
        ("box", "must be an object"),
    ],
)
def test_bad_obstacles_raise_scene_errors(bad, message):
    with pytest.raises(armopt.SceneError, match=message):
        armopt.Scene.from_obstacles([bad])

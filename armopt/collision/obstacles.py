"""A scene's obstacles as the checker uses them: padded, as coal shapes and as kernel arrays."""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np

from armopt.collision.geometry import coal_box, coal_convex
from armopt.kernels.collision import BOX, CAPSULE, CYLINDER, MESH, SPHERE, ObstacleArrays
from armopt.scene import Obstacle, Scene, Shape

_SHAPE_CODE = {Shape.BOX: BOX, Shape.SPHERE: SPHERE, Shape.CYLINDER: CYLINDER, Shape.CAPSULE: CAPSULE, Shape.MESH: MESH}


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """The obstacles of one version of a scene, each grown by its padding (as the robot must clear them).

    Attributes:
        obstacles: the padded :class:`~armopt.scene.Obstacle` objects; names: theirs.
        shapes: their coal shapes (obstacle frame); transforms: their world poses as coal transforms.
        arrays: the same for the compiled bounds (:class:`~armopt.kernels.collision.ObstacleArrays`).
        version: the scene version they were read at.
    """

    obstacles: list[Obstacle]
    names: list[str]
    shapes: list
    transforms: list
    arrays: ObstacleArrays
    version: int

    def __len__(self) -> int:
        return len(self.obstacles)

    @classmethod
    def of(cls, scene: Scene) -> ObstacleSet:
        obs: list[Obstacle] = [ob.grown() for ob in scene]
        O = len(obs)
        R = np.array([ob.T_world_obstacle[:3, :3] for ob in obs]).reshape(O, 3, 3)
        t = np.array([ob.T_world_obstacle[:3, 3] for ob in obs]).reshape(O, 3)
        params = np.zeros((O, 4))  # box: half sizes; round shapes: radius, half length; mesh: centre, radius
        for i, ob in enumerate(obs):
            if ob.shape is Shape.BOX:
                params[i, :3] = ob.size / 2.0
            elif ob.shape is Shape.MESH:
                c = (ob.vertices.min(axis=0) + ob.vertices.max(axis=0)) / 2.0
                params[i] = [*c, np.max(np.linalg.norm(ob.vertices - c, axis=1))]
            else:
                params[i, 0] = ob.radius
                params[i, 1] = (ob.length or 0.0) / 2.0
        code = np.array([_SHAPE_CODE[ob.shape] for ob in obs], dtype=np.int64)
        arrays = ObstacleArrays(np.ascontiguousarray(R), np.ascontiguousarray(t), code, params)
        transforms = [coal.Transform3s(ob.T_world_obstacle[:3, :3].copy(), ob.T_world_obstacle[:3, 3].copy()) for ob in obs]
        return cls(obs, [ob.name for ob in obs], [coal_shape(ob) for ob in obs], transforms, arrays, scene.version)

    def reference_point(self, o: int) -> np.ndarray:
        """A point of obstacle o (world frame) [m]: its centre, or a mesh obstacle's first vertex."""
        ob = self.obstacles[o]
        T = ob.T_world_obstacle
        if ob.shape is Shape.MESH:
            return T[:3, :3] @ ob.vertices[0] + T[:3, 3]
        return T[:3, 3].copy()


def coal_shape(ob: Obstacle):
    """The obstacle as a coal shape in its own frame (a box as a convex polytope, see :func:`coal_box`)."""
    if ob.shape is Shape.BOX:
        return coal_box(ob.size)
    if ob.shape is Shape.SPHERE:
        return coal.Sphere(ob.radius)
    if ob.shape is Shape.CYLINDER:
        return coal.Cylinder(ob.radius, ob.length)
    if ob.shape is Shape.CAPSULE:
        return coal.Capsule(ob.radius, ob.length)
    return coal_convex(ob.vertices, ob.faces)

"""Collision geometry and signed distances (discrete, swept, exact continuous)."""

from armopt.collision.checker import CollisionChecker, Contacts, PathCheck, SweptContacts, TrajectoryDistances
from armopt.collision.geometry import ConvexGeometry
from armopt.collision.robot_geometry import LinkCollision, LinkGeometry

__all__ = [
    "CollisionChecker",
    "Contacts",
    "ConvexGeometry",
    "LinkCollision",
    "LinkGeometry",
    "PathCheck",
    "SweptContacts",
    "TrajectoryDistances",
]

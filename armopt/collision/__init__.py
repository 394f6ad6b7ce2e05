"""Collision geometry and signed distances (discrete, swept, exact continuous)."""

from armopt.collision.checker import CONTACT_TOLERANCE, CollisionChecker, Contacts, PathCheck, SweptContacts, TrajectoryDistances
from armopt.collision.geometry import ConvexGeometry
from armopt.collision.robot_geometry import LinkCollision, LinkGeometry

__all__ = [
    "CONTACT_TOLERANCE",
    "CollisionChecker",
    "Contacts",
    "ConvexGeometry",
    "LinkCollision",
    "LinkGeometry",
    "PathCheck",
    "SweptContacts",
    "TrajectoryDistances",
]

"""Collision geometry and signed distances (discrete, swept, exact continuous)."""

from armopt.collision.checker import CONTACT_TOLERANCE, CollisionChecker, Contacts, PathCheck, SweptContacts, TrajectoryDistances
from armopt.collision.geometry import ConvexGeometry
from armopt.collision.model import CollisionModel, collision_model
from armopt.collision.robot_geometry import LinkCollision, LinkGeometry, collision_bodies, link_geometry

__all__ = [
    "CONTACT_TOLERANCE",
    "CollisionChecker",
    "CollisionModel",
    "Contacts",
    "ConvexGeometry",
    "LinkCollision",
    "LinkGeometry",
    "PathCheck",
    "SweptContacts",
    "TrajectoryDistances",
    "collision_bodies",
    "collision_model",
    "link_geometry",
]

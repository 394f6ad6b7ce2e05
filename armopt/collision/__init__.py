"""Collision geometry and signed distances (discrete, swept, exact continuous)."""

from armopt.collision.checker import CollisionChecker, Contacts, PathCheck, SweptContacts, TrajectoryDistances
from armopt.collision.geometry import ConvexGeometry

__all__ = ["CollisionChecker", "Contacts", "ConvexGeometry", "PathCheck", "SweptContacts", "TrajectoryDistances"]

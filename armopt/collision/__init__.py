"""Collision geometry and signed distances (discrete, swept, exact continuous)."""

from armopt.collision.checker import CONTACT_TOLERANCE, CollisionChecker, Contacts, PathCheck, SweptContacts, TrajectoryDistances
from armopt.collision.geometry import ConvexGeometry

__all__ = ["CONTACT_TOLERANCE", "CollisionChecker", "Contacts", "ConvexGeometry", "PathCheck", "SweptContacts", "TrajectoryDistances"]

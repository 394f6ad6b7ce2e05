"""Errors raised to users. Every public failure of armopt is an :class:`ArmoptError`."""

from __future__ import annotations

from collections.abc import Iterable


class ArmoptError(Exception):
    """Base class of every error armopt raises on purpose."""


class InvalidInputError(ArmoptError, ValueError):
    """An argument has the wrong shape, type or value (NaN, wrong joint count, ...)."""


class RobotModelError(ArmoptError):
    """A URDF/SRDF or one of its meshes could not be read or does not describe a usable robot."""


class UnknownNameError(ArmoptError, LookupError):
    """A frame, link, joint, obstacle or robot name that does not exist.

    The message lists the names that do exist, so the caller can correct it.
    """

    def __init__(self, kind: str, name: object, known: Iterable[str]):
        known = sorted(known)
        shown = ", ".join(repr(k) for k in known[:40])
        more = f" (and {len(known) - 40} more)" if len(known) > 40 else ""
        super().__init__(f"unknown {kind} {name!r}; known {kind}s: {shown}{more}")
        self.kind = kind
        self.name = name
        self.known = known


class SceneError(ArmoptError, ValueError):
    """An obstacle description is malformed (unknown shape, bad size, duplicate name, ...)."""


class ProblemFileError(ArmoptError, ValueError):
    """A problem file is not in the bench format (see ``shared/bench/README.md``)."""

"""Sequential convex optimization (TrajOpt's trust-region penalty SQP) over joint trajectories."""

from armopt.sco.optimizer import IterationRecord, OptResult, OptStatus, SQPParameters, TrajectoryProblem, optimize
from armopt.sco.path import PathPoseTerm
from armopt.sco.qp import ConvexQP
from armopt.sco.terms import (
    CollisionTerm,
    JointAccelerationCost,
    JointGoalTerm,
    JointVelocityCost,
    Layout,
    Mode,
    Penalty,
    PoseGoalTerm,
    Quadratic,
    Rows,
)

__all__ = [
    "CollisionTerm",
    "ConvexQP",
    "IterationRecord",
    "JointAccelerationCost",
    "JointGoalTerm",
    "JointVelocityCost",
    "Layout",
    "Mode",
    "OptResult",
    "OptStatus",
    "PathPoseTerm",
    "Penalty",
    "PoseGoalTerm",
    "Quadratic",
    "Rows",
    "SQPParameters",
    "TrajectoryProblem",
    "optimize",
]

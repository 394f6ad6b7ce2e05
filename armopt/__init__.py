"""armopt: trajectory optimization for robot arms, TrajOpt-style (sequential convex QPs, solved by PIQP or OSQP).

The public API is what this module exports; see ``__all__``.
"""

from armopt import control, ik, schema, sco, timing  # noqa: E402  (subpackages)
from armopt.attached import AttachedObject
from armopt.batch import BatchResult, plan_many
from armopt.collision import CollisionChecker, Contacts, LinkGeometry, PathCheck, SweptContacts, TrajectoryDistances
from armopt.constraints import ConstraintCheck, LinearMotion, PoseConstraint
from armopt.errors import (
    ArmoptError,
    InvalidInputError,
    ProblemFileError,
    RobotModelError,
    SceneError,
    UnknownNameError,
)
from armopt.ik import IKOptions, IKResult, IKStatus, solve_ik
from armopt.planner import JointGoal, PlanOptions, PlanResult, PlanStatus, PoseGoal, TimeParameterization, plan
from armopt.problem import Problem, load_problem, load_robot
from armopt.program import ProgramResult, Segment, plan_program
from armopt.robot import Robot
from armopt.scene import Obstacle, Scene, Shape
from armopt.timing import Payload, TimedTrajectory, TimingError
from armopt.transforms import matrix_to_pose, pose_to_matrix

__version__ = "0.1.0"

__all__ = [
    "sco",
    "schema",
    "AttachedObject",
    "ConstraintCheck",
    "LinearMotion",
    "PoseConstraint",
    "ProgramResult",
    "Segment",
    "plan_program",
    "plan",
    "plan_many",
    "BatchResult",
    "TimeParameterization",
    "PoseGoal",
    "PlanStatus",
    "PlanResult",
    "PlanOptions",
    "JointGoal",
    "ArmoptError",
    "CollisionChecker",
    "Contacts",
    "IKOptions",
    "IKResult",
    "IKStatus",
    "InvalidInputError",
    "LinkGeometry",
    "Obstacle",
    "PathCheck",
    "Problem",
    "ProblemFileError",
    "Robot",
    "RobotModelError",
    "Scene",
    "SceneError",
    "Shape",
    "SweptContacts",
    "TimedTrajectory",
    "TimingError",
    "Payload",
    "control",
    "TrajectoryDistances",
    "UnknownNameError",
    "ik",
    "load_problem",
    "load_robot",
    "matrix_to_pose",
    "pose_to_matrix",
    "solve_ik",
    "timing",
]

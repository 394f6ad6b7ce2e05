"""Time parameterization: trapezoidal profiles, C² cubic splines, jerk-limited and torque-limited timing."""

from armopt.timing.jerk import DEFAULT_JERK_SCALE, TimingError, default_jerk_limits, jerk_limited, point_to_point_jerk
from armopt.timing.spline import cubic_spline
from armopt.timing.torque import Payload, dynamics_model, effort_limits, inverse_dynamics, torque_limited
from armopt.timing.trajectory import TimedTrajectory
from armopt.timing.trapezoid import Sync, concatenate, point_to_point, profile_duration, trapezoidal

__all__ = [
    "DEFAULT_JERK_SCALE",
    "Payload",
    "Sync",
    "TimedTrajectory",
    "TimingError",
    "concatenate",
    "cubic_spline",
    "default_jerk_limits",
    "dynamics_model",
    "effort_limits",
    "inverse_dynamics",
    "jerk_limited",
    "point_to_point",
    "point_to_point_jerk",
    "profile_duration",
    "torque_limited",
    "trapezoidal",
]

"""Time parameterization: trapezoidal profiles and C² cubic splines within joint limits."""

from armopt.timing.spline import cubic_spline
from armopt.timing.trajectory import TimedTrajectory
from armopt.timing.trapezoid import Sync, concatenate, point_to_point, profile_duration, trapezoidal

__all__ = ["Sync", "TimedTrajectory", "concatenate", "cubic_spline", "point_to_point", "profile_duration", "trapezoidal"]

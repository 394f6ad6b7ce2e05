"""A timed joint trajectory: piecewise cubic polynomials in time, one per joint."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from typing_extensions import NotRequired, TypedDict

from armopt._validate import as_float_array, as_positive_vector, positive_float
from armopt.errors import InvalidInputError
from armopt.schema import Array3, Vector


class TrajectoryData(TypedDict):
    """A :class:`TimedTrajectory` as JSON: piece boundaries (K + 1,) [s] and cubic coefficients (K, 4, n)."""

    breaks: Vector
    coefficients: Array3
    joint_names: NotRequired[list[str] | None]


class TimedTrajectory:
    """Joint positions q(t) for t in [0, duration], as piecewise cubics.

    On piece k, t in [breaks[k], breaks[k+1]] and τ = t − breaks[k]:
    ``q(t) = c[k,0] + c[k,1] τ + c[k,2] τ² + c[k,3] τ³`` for every joint at once.

    Args:
        breaks: (K + 1,) increasing times [s], starting at 0.
        coefficients: (K, 4, n) polynomial coefficients per piece.
        joint_names: optional names, used by :meth:`to_joint_trajectory`.

    Velocities and accelerations are the analytic derivatives; :meth:`peak_velocity` and
    :meth:`peak_acceleration` are exact (not sampled) maxima.
    """

    def __init__(self, breaks: np.ndarray, coefficients: np.ndarray, joint_names: Sequence[str] | None = None):
        self.breaks = np.asarray(breaks, dtype=float)
        self.coefficients = np.asarray(coefficients, dtype=float)
        if self.coefficients.ndim != 3 or self.coefficients.shape[1] != 4 or len(self.breaks) != len(self.coefficients) + 1:
            raise InvalidInputError("TimedTrajectory needs breaks (K+1,) and coefficients (K, 4, n)")
        self.joint_names = list(joint_names) if joint_names is not None else None

    @property
    def duration(self) -> float:
        """Total time [s]."""
        return float(self.breaks[-1] - self.breaks[0])

    @property
    def n_joints(self) -> int:
        return self.coefficients.shape[2]

    @property
    def start(self) -> np.ndarray:
        return self.coefficients[0, 0].copy()

    @property
    def end(self) -> np.ndarray:
        return self.sample(self.duration)[0]

    def sample(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities, accelerations at time(s) ``t`` [s] (clamped to [0, duration]).

        Returns:
            (q, qd, qdd), each (n,) for a scalar ``t`` or (k, n) for an array.
        """
        ts = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(ts)):
            raise InvalidInputError("t must be finite")
        scalar = ts.ndim == 0
        ts = np.clip(np.atleast_1d(ts), self.breaks[0], self.breaks[-1])
        k = np.clip(np.searchsorted(self.breaks, ts, side="right") - 1, 0, len(self.coefficients) - 1)
        tau = (ts - self.breaks[k])[:, None]
        c = self.coefficients[k]
        q = c[:, 0] + tau * (c[:, 1] + tau * (c[:, 2] + tau * c[:, 3]))
        qd = c[:, 1] + tau * (2 * c[:, 2] + 3 * tau * c[:, 3])
        qdd = 2 * c[:, 2] + 6 * tau * c[:, 3]
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    def sample_jerk(self, t: float | np.ndarray) -> np.ndarray:
        """Jerk d³q/dt³ at time(s) ``t`` [s]: constant on each piece (the right-hand value at a break).

        Returns:
            (n,) for a scalar ``t`` or (k, n) for an array.
        """
        ts = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(ts)):
            raise InvalidInputError("t must be finite")
        k = np.clip(np.searchsorted(self.breaks, np.atleast_1d(ts), side="right") - 1, 0, len(self.coefficients) - 1)
        jerk = 6.0 * self.coefficients[k, 3]
        return jerk[0] if ts.ndim == 0 else jerk

    def resample(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample every ``dt`` [s] from 0, always including the end time.

        Returns:
            (times (m,), positions (m, n), velocities (m, n), accelerations (m, n)).
        """
        step = positive_float(dt, "dt")
        times = np.arange(0.0, self.duration, step)
        times = np.append(times, self.duration) if len(times) == 0 or times[-1] < self.duration else times
        q, qd, qdd = self.sample(times)
        return times, q, qd, qdd

    def peak_velocity(self) -> np.ndarray:
        """Exact max |q̇| per joint over the whole trajectory, (n,)."""
        return self.piece_peak_velocity().max(axis=0)

    def piece_peak_velocity(self) -> np.ndarray:
        """Exact max |q̇| of every joint on every piece, (K, n)."""
        c, h = self.coefficients, np.diff(self.breaks)[:, None]
        ends = np.stack([c[:, 1], c[:, 1] + 2 * c[:, 2] * h + 3 * c[:, 3] * h * h])
        peak = np.abs(ends).max(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(c[:, 3] != 0, -c[:, 2] / (3 * c[:, 3]), -1.0)
        inside = (tau > 0) & (tau < h)
        vertex = np.abs(c[:, 1] + 2 * c[:, 2] * tau + 3 * c[:, 3] * tau * tau)
        return np.where(inside, np.maximum(peak, vertex), peak)

    def position_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact (min, max) of every joint's position over the trajectory, each (n,)."""
        lo, hi = self.piece_position_bounds()
        return lo.min(axis=0), hi.max(axis=0)

    def piece_position_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact (min, max) of every joint's position on every piece, each (K, n).

        A cubic between knots can pass beyond both knot values; its extremes are at the piece ends
        or where the velocity (a quadratic) vanishes inside the piece.
        """
        c, h = self.coefficients, np.diff(self.breaks)[:, None]
        end = c[:, 0] + c[:, 1] * h + c[:, 2] * h**2 + c[:, 3] * h**3
        lo, hi = np.minimum(c[:, 0], end), np.maximum(c[:, 0], end)
        a, b, cc = 3 * c[:, 3], 2 * c[:, 2], c[:, 1]  # q̇ = a τ² + b τ + cc
        disc = b * b - 4 * a * cc
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(np.where(disc >= 0, disc, np.nan))
            lin = np.where(b != 0, -cc / b, np.nan)
            taus = [np.where(a != 0, (-b + root) / (2 * a), lin), np.where(a != 0, (-b - root) / (2 * a), lin)]
        for tau in taus:
            inside = (tau > 0) & (tau < h)
            tau = np.where(inside, tau, 0.0)
            q = c[:, 0] + tau * (c[:, 1] + tau * (c[:, 2] + tau * c[:, 3]))
            lo = np.minimum(lo, np.where(inside, q, np.inf))
            hi = np.maximum(hi, np.where(inside, q, -np.inf))
        return lo, hi

    def peak_acceleration(self) -> np.ndarray:
        """Exact max |q̈| per joint, (n,) (acceleration is linear on each piece)."""
        c, h = self.coefficients, np.diff(self.breaks)[:, None]
        return np.max(np.maximum(np.abs(2 * c[:, 2]), np.abs(2 * c[:, 2] + 6 * c[:, 3] * h)), axis=0)

    def peak_jerk(self) -> np.ndarray:
        """Exact max |d³q/dt³| per joint, (n,) (jerk is constant on each piece)."""
        return np.max(np.abs(6.0 * self.coefficients[:, 3]), axis=0)

    def max_violation(self, vmax: object, amax: object, jmax: object | None = None) -> float:
        """Largest relative excess over the limits, max(|q̇|/vmax, |q̈|/amax[, |jerk|/jmax]) − 1, or 0.0 if within."""
        v = as_positive_vector(vmax, "vmax", self.n_joints)
        a = as_positive_vector(amax, "amax", self.n_joints)
        ratio = max(float(np.max(self.peak_velocity() / v)), float(np.max(self.peak_acceleration() / a)))
        if jmax is not None:
            ratio = max(ratio, float(np.max(self.peak_jerk() / as_positive_vector(jmax, "jmax", self.n_joints))))
        return max(0.0, ratio - 1.0)

    def to_joint_trajectory(self, joint_names: Sequence[str] | None = None, dt: float | None = 0.01) -> dict:
        """A ROS ``trajectory_msgs/JointTrajectory``-shaped dict.

        Args:
            joint_names: defaults to the trajectory's own.
            dt: sample period [s]; ``None`` gives one point per break (exact for a controller that
                interpolates quintically between points, for C² trajectories).
        """
        names = list(joint_names) if joint_names is not None else self.joint_names
        if names is None or len(names) != self.n_joints:
            raise InvalidInputError(f"to_joint_trajectory needs {self.n_joints} joint names; got {names}")
        times = self.breaks - self.breaks[0] if dt is None else self.resample(dt)[0]
        q, qd, qdd = self.sample(times)
        points = []
        for t, p, v, a in zip(times, q, qd, qdd):
            sec = int(np.floor(t))
            points.append(
                {
                    "positions": p.tolist(),
                    "velocities": v.tolist(),
                    "accelerations": a.tolist(),
                    "time_from_start": {"sec": sec, "nanosec": int(round((t - sec) * 1e9)) % 1_000_000_000},
                }
            )
        return {"joint_names": names, "points": points}

    @classmethod
    def __get_pydantic_core_schema__(cls, source, handler):
        """Its boundary form (:mod:`armopt.schema`): ``{"breaks", "coefficients", "joint_names"}``,
        arrays as lists of floats; validating it builds (and checks) a TimedTrajectory."""
        from pydantic_core import core_schema

        wire = handler.generate_schema(TrajectoryData)

        def build(d: dict) -> TimedTrajectory:
            return cls(d["breaks"], d["coefficients"], d.get("joint_names"))

        def parts(t: TimedTrajectory) -> dict:
            return {"breaks": t.breaks, "coefficients": t.coefficients, "joint_names": t.joint_names}

        from_wire = core_schema.no_info_after_validator_function(build, wire)
        return core_schema.json_or_python_schema(
            json_schema=from_wire,
            python_schema=core_schema.union_schema([core_schema.is_instance_schema(cls), from_wire]),
            serialization=core_schema.plain_serializer_function_ser_schema(parts, return_schema=wire),
        )

    def __repr__(self) -> str:
        return f"TimedTrajectory(duration={self.duration:.3f} s, pieces={len(self.coefficients)}, joints={self.n_joints})"


def check_limits(vmax: object, amax: object, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration limits as positive (n,) vectors (a scalar applies to every joint)."""
    return as_positive_vector(vmax, "vmax", n), as_positive_vector(amax, "amax", n)


def check_waypoints(waypoints: object) -> np.ndarray:
    W = np.asarray(waypoints, dtype=float) if not isinstance(waypoints, np.ndarray) else waypoints
    if np.ndim(W) == 1:
        W = np.asarray(W, dtype=float)[None]
    return as_float_array(W, "waypoints", (None, None))

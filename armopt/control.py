"""Feedback gains along a timed trajectory: time-varying LQR of the linearized rigid-body dynamics.

The arm's state is x = [q; q̇] and its dynamics q̈ = ABA(q, q̇, τ) (pinocchio's articulated-body
algorithm). Along the reference (q_ref(t), q̇_ref(t), q̈_ref(t)) the feedforward torque is
τ_ff = RNEA(q_ref, q̇_ref, q̈_ref), and the deviation δx = x − x_ref obeys, to first order,
δẋ = A(t) δx + B(t) δτ with A = [[0, I], [∂q̈/∂q, ∂q̈/∂q̇]] and B = [[0], [M⁻¹]]
(``pinocchio.computeABADerivatives``). Each step of ``dt`` is discretized exactly (zero-order hold,
a matrix exponential) and the finite-horizon discrete Riccati recursion runs backwards from the
infinite-horizon solution at the final (resting) state, giving gains K(t) (n, 2n) so that

    τ(t) = τ_ff(t) − K(t) [q − q_ref(t); q̇ − q̇_ref(t)]

minimizes Σ (δxᵀ Q δx + δτᵀ R δτ) dt over the motion (Drake's ``FiniteHorizonLinearQuadraticRegulator``
does the same in continuous time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import scipy.linalg

from armopt import schema
from armopt._validate import as_float_array, positive_float
from armopt.errors import InvalidInputError
from armopt.schema import Array3, Matrix, Vector
from armopt.timing.torque import Payload, _Dynamics, dynamics_model
from armopt.timing.trajectory import TimedTrajectory

#: Gain schedule step [s]: the Riccati recursion runs on this grid; gains between are interpolated
#: linearly. 10 ms is ten times faster than the closed loop the benchmark's weights give (~10 Hz)
#: and keeps a 5 s trajectory to 500 steps.
DEFAULT_DT = 0.01


@dataclass
class TrackingGains:
    """Time-varying feedback gains along a trajectory.

    Attributes:
        times: (N,) [s], from 0 to the trajectory's duration.
        K: (N, n, 2n) gains [N·m/rad, N·m·s/rad] on [q − q_ref; q̇ − q̇_ref].
        feedforward: (N, n) τ_ff(t) [N·m] by inverse dynamics.
        trajectory: the reference.
        joint_names: the joints, in order.
    """

    __pydantic_config__ = schema.LENIENT  # JSON: armopt.schema.dump_json / load (arrays as lists of floats)

    times: Vector
    K: Array3
    feedforward: Matrix
    trajectory: TimedTrajectory
    joint_names: list[str]

    def gain(self, t: float) -> np.ndarray:
        """K(t) (n, 2n), linear between the schedule's times (held beyond its ends)."""
        t = min(max(float(t), self.times[0]), self.times[-1])
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)) if len(self.times) > 1 else 0
        if len(self.times) == 1:
            return self.K[0]
        w = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        return (1 - w) * self.K[k] + w * self.K[k + 1]

    def torque(self, robot, t: float, q: np.ndarray, qd: np.ndarray, payload: Payload | None = None) -> np.ndarray:
        """τ = τ_ff(t) − K(t) [q − q_ref(t); q̇ − q̇_ref(t)] [N·m], τ_ff by RNEA at the reference."""
        dyn = _Dynamics(robot, dynamics_model(robot, payload))
        qr, qdr, qddr = self.trajectory.sample(t)
        return dyn.rnea(qr, qdr, qddr) - self.gain(t) @ np.concatenate([q - qr, qd - qdr])

    def to_joint_trajectory(self) -> dict:
        """A ROS ``trajectory_msgs/JointTrajectory``-shaped dict at the schedule's times, each point with
        positions, velocities, accelerations and ``effort`` (τ_ff); the gains stay in its JSON (``armopt.schema.dump``)
        (JointTrajectory has no field for them)."""
        q, qd, qdd = self.trajectory.sample(self.times)
        points = []
        for t, p, v, a, e in zip(self.times, q, qd, qdd, self.feedforward):
            sec = int(np.floor(t))
            points.append(
                {
                    "positions": p.tolist(),
                    "velocities": v.tolist(),
                    "accelerations": a.tolist(),
                    "effort": e.tolist(),
                    "time_from_start": {"sec": sec, "nanosec": int(round((t - sec) * 1e9)) % 1_000_000_000},
                }
            )
        return {"joint_names": self.joint_names, "points": points}


def _weights(Q: object, R: object, n: int) -> tuple[np.ndarray, np.ndarray]:
    def square(value, name, m):
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(m, float(arr))
        arr = np.diag(arr) if arr.ndim == 1 else arr
        arr = as_float_array(arr, name, (m, m))
        return arr

    Qm, Rm = square(Q, "Q", 2 * n), square(R, "R", n)
    if not np.allclose(Qm, Qm.T) or np.linalg.eigvalsh(Qm).min() < -1e-12:
        raise InvalidInputError("Q must be symmetric positive semidefinite, (2n, 2n) or its diagonal (2n,)")
    if not np.allclose(Rm, Rm.T) or np.linalg.eigvalsh(Rm).min() <= 0:
        raise InvalidInputError("R must be symmetric positive definite, (n, n) or its diagonal (n,)")
    return Qm, Rm


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization of ẋ = A x + B u over ``dt`` [s]: (Ad, Bd) from one matrix exponential."""
    nx, nu = B.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx], M[:nx, nx:] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:nx, :nx], E[:nx, nx:]


def riccati_backward(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray, S_final: np.ndarray) -> np.ndarray:
    """Finite-horizon discrete LQR: gains K_k (N, m, nx) for x_{k+1} = Ad_k x_k + Bd_k u_k minimizing
    Σ x_kᵀ Q x_k + u_kᵀ R u_k + x_Nᵀ S_final x_N, from S_k = Q + Aᵀ S_{k+1} (A − B K_k),
    K_k = (R + Bᵀ S_{k+1} B)⁻¹ Bᵀ S_{k+1} A.

    Args:
        Ad: (N, nx, nx); Bd: (N, nx, m); Q: (nx, nx); R: (m, m); S_final: (nx, nx).
    """
    N = Ad.shape[0]
    K = np.empty((N, Bd.shape[2], Ad.shape[1]))
    S = S_final
    for k in range(N - 1, -1, -1):
        A, B = Ad[k], Bd[k]
        SB = S @ B
        K[k] = np.linalg.solve(R + B.T @ SB, SB.T @ A)
        S = Q + A.T @ S @ (A - B @ K[k])
        S = (S + S.T) / 2
    return K


def linearize(model: pin.Model, data: pin.Data, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ẋ = f(x, τ), x = [q; q̇], at (q, q̇, τ), from pinocchio's ABA derivatives."""
    n = model.nv
    pin.computeABADerivatives(model, data, q, qd, tau)
    Minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n], A[n:, n:] = data.ddq_dq, data.ddq_dv
    B = np.zeros((2 * n, n))
    B[n:] = Minv
    return A, B


def tracking_gains(
    robot, trajectory: TimedTrajectory, Q: object, R: object, *, dt: float = DEFAULT_DT, payload: Payload | None = None
) -> TrackingGains:
    """Time-varying LQR gains that track ``trajectory`` (see the module docstring).

    Args:
        robot: an :class:`armopt.Robot` with inertias (revolute/prismatic joints).
        trajectory: the reference, at rest at its end.
        Q: state weight, (2n, 2n) or its diagonal (2n,) or a scalar [1/rad², s²/rad²].
        R: torque weight, (n, n) or (n,) or a scalar [1/(N·m)²].
        dt: schedule step [s].
        payload: a :class:`armopt.timing.Payload` the arm carries.

    Raises:
        RobotModelError: no inertias in the URDF.
        InvalidInputError: bad weights, dt, or a trajectory of another dimension.
    """
    n = robot.n
    if trajectory.n_joints != n:
        raise InvalidInputError(f"trajectory has {trajectory.n_joints} joints; the robot {n}")
    Qm, Rm = _weights(Q, R, n)
    step = positive_float(dt, "dt")
    model = dynamics_model(robot, payload)
    if model.nq != model.nv:
        raise InvalidInputError("tracking_gains handles revolute and prismatic joints only (continuous joints have nq = 2)")
    data = model.createData()
    steps = max(1, int(np.ceil(trajectory.duration / step)))
    times = np.linspace(0.0, trajectory.duration, steps + 1)
    q, qd, qdd = trajectory.sample(times)
    tau = np.array([pin.rnea(model, data, a, b, c) for a, b, c in zip(q, qd, qdd)])
    h = times[1] - times[0] if steps > 0 and trajectory.duration > 0 else step
    Ad = np.empty((steps + 1, 2 * n, 2 * n))
    Bd = np.empty((steps + 1, 2 * n, n))
    for k in range(steps + 1):
        A, B = linearize(model, data, q[k], qd[k], tau[k])
        Ad[k], Bd[k] = discretize(A, B, h)
    Qd, Rd = Qm * h, Rm * h
    S_final = scipy.linalg.solve_discrete_are(Ad[-1], Bd[-1], Qd, Rd)
    K = riccati_backward(Ad, Bd, Qd, Rd, S_final)
    return TrackingGains(times, K, tau, trajectory, list(robot.joint_names))


def simulate(
    robot,
    trajectory: TimedTrajectory,
    gains: TrackingGains | None = None,
    *,
    q0: object | None = None,
    dt: float = 1e-3,
    payload: Payload | None = None,
    model_payload: Payload | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the arm on pinocchio's forward dynamics (ABA, semi-implicit Euler at ``dt``) under
    τ = τ_ff(t) (open loop, ``gains=None``) or τ_ff(t) − K(t) δx (closed loop).

    Args:
        q0: start (default: the trajectory's), at rest.
        payload: what the simulated arm really carries; ``model_payload``: what τ_ff assumes.

    Returns:
        (times (m,), q (m, n), q̇ (m, n)).
    """
    step = positive_float(dt, "dt")
    plant = dynamics_model(robot, payload)
    pdata = plant.createData()
    ctrl = dynamics_model(robot, model_payload)
    cdata = ctrl.createData()
    times = np.arange(0.0, trajectory.duration + step / 2, step)
    q = trajectory.start if q0 is None else as_float_array(q0, "q0", (robot.n,)).copy()
    qd = np.zeros(robot.n)
    Q, Qd = np.empty((len(times), robot.n)), np.empty((len(times), robot.n))
    qr, qdr, qddr = trajectory.sample(times)
    for k, t in enumerate(times):
        Q[k], Qd[k] = q, qd
        tau = pin.rnea(ctrl, cdata, qr[k], qdr[k], qddr[k])
        if gains is not None:
            tau = tau - gains.gain(t) @ np.concatenate([q - qr[k], qd - qdr[k]])
        qdd = pin.aba(plant, pdata, q, qd, tau)
        qd = qd + step * qdd
        q = q + step * qd
    return times, Q, Qd

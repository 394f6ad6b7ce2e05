"""TOPP-RA as the toppra package computes it, on armopt's geometric path: the reference the
torque-limited timing is tested (tests/test_torque.py) and benchmarked (benchmarks/timing.py) against."""

from __future__ import annotations

import numpy as np


class _CurvePath:
    """A piecewise cubic p(s) (armopt.timing.torque.geometric_path) as a toppra geometric path."""

    def __init__(self, traj):
        self.traj = traj

    def __call__(self, s, order=0):
        return self.traj.sample(s)[order]

    @property
    def dof(self):
        return self.traj.n_joints

    @property
    def path_interval(self):
        return np.array([0.0, self.traj.duration])


def toppra_torque(W, dyn, vmax, amax, effort, grid=1000):
    """Plain TOPP-RA (the toppra package) on armopt's geometric path: |τ| ≤ effort by the same RNEA."""
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    from toppra.constraint import DiscretizationType, LinearConstraint
    from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

    from armopt.timing.torque import geometric_path

    n = len(effort)

    class Torque(LinearConstraint):
        def __init__(self):
            super().__init__()
            self.set_discretization_type(DiscretizationType.Interpolation)
            self.identical = True

        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            P, Ps, Pss = path.traj.sample(gridpoints)
            zero = np.zeros(n)
            c = np.array([dyn.gravity(q) for q in P])
            a = np.array([dyn.rnea(q, zero, qs) for q, qs in zip(P, Ps)]) - c
            b = np.array([dyn.rnea(q, qs, qss) for q, qs, qss in zip(P, Ps, Pss)]) - c
            F = np.vstack([np.eye(n), -np.eye(n)])
            return canlinear_colloc_to_interpolate(a, b, c, F, np.concatenate([effort, effort]), None, None, gridpoints, identical=True)

    curve = geometric_path(W)
    cons = [
        constraint.JointVelocityConstraint(np.stack([-vmax, vmax], axis=1)),
        constraint.JointAccelerationConstraint(np.stack([-amax, amax], axis=1)),
        Torque(),
    ]
    inst = algo.TOPPRA(cons, _CurvePath(curve), gridpoints=np.linspace(0, curve.duration, grid), parametrizer="ParametrizeConstAccel")
    return inst.compute_trajectory(0, 0)

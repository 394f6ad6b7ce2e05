"""Time parameterization: limit violations at 1 kHz, duration against toppra, time per call.

    python benchmarks/timing.py [--paths 50] [--problems DIR]

Paths: random 7-joint paths of 50 waypoints, two kinds — "smooth" (a few random sinusoids per
joint, like an optimizer's output) and "walk" (a random walk: the acceleration changes sign at
nearly every waypoint) — plus, when the planner exists, the planner's outputs on the bench problems.

* violations: samples at 1 kHz of every trajectory where |q̇| > vmax or |q̈| > amax (any joint).
* ratio: armopt's spline duration / toppra's time-optimal duration *for the same geometric path*
  (toppra is given our spline's own knots, positions and clamped ends, so both time one curve).
* time per call (median) for armopt's cubic_spline and point_to_point, toppra, and ruckig (free
  version: no intermediate waypoints, so one rest-to-rest call per segment, like point_to_point).
Needs ``pip install toppra ruckig`` in the benchmark environment; peers that are missing are skipped.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
from _common import DEV_PROBLEMS, pin_to_one_core, problem_files

import armopt
from armopt.timing import cubic_spline, point_to_point

VMAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # Franka's published limits [rad/s]
AMAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # [rad/s²]


def _paths(n: int, rng: np.random.Generator):
    u = np.linspace(0, 1, 50)[:, None]
    for _ in range(n):
        yield "smooth", sum(rng.normal(size=(1, 7)) * np.sin(np.pi * f * u + rng.uniform(0, 6, (1, 7))) for f in (1, 2, 3))
        yield "walk", np.cumsum(rng.normal(scale=0.2, size=(50, 7)), axis=0)


def _violations(traj, vmax, amax) -> int:
    _, _, qd, qdd = traj.resample(1e-3)
    return int(np.sum(np.any((np.abs(qd) > vmax * (1 + 1e-9)) | (np.abs(qdd) > amax * (1 + 1e-9)), axis=1)))


def _median_ms(fn, repeats=7) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


def _toppra(traj, vmax, amax):
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    path = ta.SplineInterpolator(traj.breaks, traj.sample(traj.breaks)[0], bc_type="clamped")
    cons = [
        constraint.JointVelocityConstraint(np.stack([-vmax, vmax], axis=1)),
        constraint.JointAccelerationConstraint(np.stack([-amax, amax], axis=1)),
    ]
    inst = algo.TOPPRA(cons, path, gridpoints=np.linspace(0, traj.duration, 1000), parametrizer="ParametrizeConstAccel")
    return inst.compute_trajectory(0, 0)


def _ruckig_chain(W, vmax, amax):
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    otg, total = Ruckig(W.shape[1]), 0.0
    for a, b in zip(W[:-1], W[1:]):
        inp = InputParameter(W.shape[1])
        inp.current_position, inp.target_position = a.tolist(), b.tolist()
        inp.max_velocity, inp.max_acceleration = vmax.tolist(), amax.tolist()
        inp.max_jerk = [1e6] * W.shape[1]
        traj = Trajectory(W.shape[1])
        if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
            raise RuntimeError("ruckig failed")
        total += traj.duration
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--paths", type=int, default=50, help="random paths of each kind")
    parser.add_argument("--problems", default=str(DEV_PROBLEMS), help="bench problems to plan and time (needs armopt.plan)")
    args = parser.parse_args()
    pin_to_one_core()
    logging.getLogger("toppra").setLevel(logging.ERROR)
    try:
        import toppra  # noqa: F401

        have_toppra = True
    except ImportError:
        have_toppra = False
        print("toppra not installed: no duration ratio (pip install toppra)")
    try:
        import ruckig  # noqa: F401

        have_ruckig = True
    except ImportError:
        have_ruckig = False
        print("ruckig not installed: no ruckig timing (pip install ruckig)")
    rng = np.random.default_rng(0)
    cases = list(_paths(args.paths, rng))
    if hasattr(armopt, "plan"):
        for f in problem_files(args.problems):
            p = armopt.load_problem(f)
            result = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints))
            if result.success:
                cases.append(("planner", result.waypoints))
    stats: dict[str, dict[str, list]] = {}
    for kind, W in cases:
        s = stats.setdefault(kind, {"viol": [], "samples": [], "ratio": [], "ours": [], "p2p": [], "toppra": [], "ruckig": []})
        traj = cubic_spline(W, VMAX, AMAX)
        s["viol"].append(_violations(traj, VMAX, AMAX) + _violations(point_to_point(W, VMAX, AMAX), VMAX, AMAX))
        s["samples"].append(int(traj.duration * 1000) + 1)
        s["ours"].append(_median_ms(lambda W=W: cubic_spline(W, VMAX, AMAX)))
        s["p2p"].append(_median_ms(lambda W=W: point_to_point(W, VMAX, AMAX)))
        if have_toppra:
            optimal = _toppra(traj, VMAX, AMAX)
            if optimal is None:  # toppra found the path infeasible on its grid: no ratio for it
                s["toppra_failed"] = s.get("toppra_failed", 0) + 1
            else:
                s["ratio"].append(traj.duration / optimal.duration)
                s["toppra"].append(_median_ms(lambda traj=traj: _toppra(traj, VMAX, AMAX), repeats=3))
        if have_ruckig:
            s["ruckig"].append(_median_ms(lambda W=W: _ruckig_chain(W, VMAX, AMAX)))
    print(f"armopt {armopt.__version__} timing, Franka limits, one core; medians (p95 for the ratio in brackets)")
    print(f"{'paths':9} {'n':>4} {'violations @1kHz':>17} {'spline/toppra':>18} {'spline':>9} {'p2p':>8} {'toppra':>9} {'ruckig':>9}")
    for kind, s in stats.items():
        ratio = f"{np.median(s['ratio']):.3f} [{np.percentile(s['ratio'], 95):.3f}]" if s["ratio"] else "-"
        tp = f"{np.median(s['toppra']):.2f}ms" if s["toppra"] else "-"
        rk = f"{np.median(s['ruckig']):.2f}ms" if s["ruckig"] else "-"
        print(
            f"{kind:9} {len(s['ours']):4d} {sum(s['viol']):7d} of {sum(s['samples']) * 2:<8d} {ratio:>18} "
            f"{np.median(s['ours']):7.2f}ms {np.median(s['p2p']):6.2f}ms {tp:>9} {rk:>9}"
        )
        if s.get("toppra_failed"):
            print(f"          toppra returned no trajectory for {s['toppra_failed']} of these paths (left out of the ratio)")


if __name__ == "__main__":
    main()

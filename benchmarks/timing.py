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

Execution section (``--section exec``, issue 15), on the same paths, Franka limits, jerk limits
``armopt.timing.default_jerk_limits`` (10 × amax) and the Panda's URDF inertias and efforts:

* jerk_limited: violations of |q̇|, |q̈|, |jerk| at 1 kHz samples (and the exact peaks in between);
  duration over Ruckig's stopping at every waypoint (each segment one time-synchronized Ruckig call
  with the same v/a/j limits), and over TOPP-RA's acceleration-limited optimum on the same curve (a
  lower bound: no jerk limit); point to point (first → last waypoint) over Ruckig's; time per call.
* torque_limited: |τ| violations at 2 kHz (1 kHz and the midpoints) for armopt and for plain TOPP-RA
  (1000 grid points, no margin) on the same path; duration over that TOPP-RA's; time per call.
* gains: closed-loop simulation (pinocchio ABA, 1 kHz) of the jerk-limited trajectory from a start
  perturbed by ±0.05 rad per joint: end error with tracking_gains over the open-loop error.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np
from _common import DEV_PROBLEMS, REPO, pin_to_one_core, problem_files

import armopt
from armopt.timing import cubic_spline, point_to_point

sys.path.insert(0, str(REPO))  # the toppra reference lives beside the tests that use it
from tests.toppra_reference import toppra_torque  # noqa: E402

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
    parser.add_argument(
        "--section", choices=["spline", "exec", "all"], default="all", help="spline timing, execution (jerk/torque/gains), or both"
    )
    parser.add_argument(
        "--sims", type=int, default=5, help="closed-loop simulations per random path kind (all planner paths are simulated)"
    )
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
    robot = None
    if hasattr(armopt, "plan"):
        for f in problem_files(args.problems):
            p = armopt.load_problem(f)
            robot = p.robot
            result = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints))
            if result.success:
                cases.append(("planner", result.waypoints))
    if args.section in ("exec", "all"):
        _exec_section(cases, robot, have_toppra, have_ruckig, args.sims)
    if args.section == "exec":
        return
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


def _ruckig_jerk_chain(W, vmax, amax, jmax) -> float:
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    n, total = W.shape[1], 0.0
    otg = Ruckig(n)
    for a, b in zip(W[:-1], W[1:]):
        inp = InputParameter(n)
        inp.current_position, inp.target_position = a.tolist(), b.tolist()
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax.tolist(), amax.tolist(), jmax.tolist()
        traj = Trajectory(n)
        if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
            raise RuntimeError("ruckig failed")
        total += traj.duration
    return total


def _jerk_violations(traj, vmax, amax, jmax) -> int:
    t, _, qd, qdd = traj.resample(1e-3)
    jerk = traj.sample_jerk(t)
    tol = 1 + 1e-9
    bad = (np.abs(qd) > vmax * tol) | (np.abs(qdd) > amax * tol) | (np.abs(jerk) > jmax * tol)
    return int(np.sum(np.any(bad, axis=1))) + int(traj.max_violation(vmax, amax, jmax) > 1e-9)


def _torque_samples(traj_fn, duration, dyn) -> np.ndarray:
    ts = np.arange(0.0, duration, 5e-4)  # 1 kHz and every midpoint
    q, qd, qdd = traj_fn(ts)
    return np.abs(dyn.torques(q, qd, qdd))


def _exec_section(cases, robot, have_toppra, have_ruckig, sims) -> None:
    from armopt.control import simulate, tracking_gains
    from armopt.timing import default_jerk_limits, effort_limits, jerk_limited, point_to_point_jerk, torque_limited
    from armopt.timing.torque import _Dynamics, dynamics_model

    jmax = default_jerk_limits(AMAX)
    dyn = effort = None
    if robot is not None:
        dyn = _Dynamics(robot, dynamics_model(robot))
        effort = effort_limits(robot)
    stats: dict[str, dict[str, list]] = {}
    for kind, W in cases:
        s = stats.setdefault(
            kind,
            {
                k: []
                for k in (
                    "jv",
                    "samples",
                    "vs_ruckig",
                    "vs_toppra",
                    "p2p",
                    "ms",
                    "tv",
                    "tv_ref",
                    "t_ratio",
                    "tms",
                    "track",
                    "closed",
                    "diverged",
                    "gms",
                )
            },
        )
        traj = jerk_limited(W, VMAX, AMAX, jmax)
        s["jv"].append(_jerk_violations(traj, VMAX, AMAX, jmax))
        s["samples"].append(int(traj.duration * 1000) + 1)
        s["ms"].append(_median_ms(lambda W=W: jerk_limited(W, VMAX, AMAX, jmax)))
        if have_ruckig:
            s["vs_ruckig"].append(traj.duration / _ruckig_jerk_chain(W, VMAX, AMAX, jmax))
            p2p = point_to_point_jerk(W[0], W[-1], VMAX, AMAX, jmax)
            s["p2p"].append(p2p.duration / _ruckig_jerk_chain(W[[0, -1]], VMAX, AMAX, jmax))
            s["jv"][-1] += _jerk_violations(p2p, VMAX, AMAX, jmax)
        if have_toppra:
            optimal = _toppra(traj, VMAX, AMAX)
            if optimal is not None:
                s["vs_toppra"].append(traj.duration / optimal.duration)
        if dyn is None or not have_toppra:
            continue
        tl = torque_limited(robot, W, VMAX, AMAX)
        s["tms"].append(_median_ms(lambda W=W: torque_limited(robot, W, VMAX, AMAX), repeats=3))
        tau = _torque_samples(tl.sample, tl.duration, dyn)
        s["tv"].append(int(np.sum(np.any(tau > effort * (1 + 1e-9), axis=1))) + int(tl.max_violation(VMAX, AMAX) > 1e-9))
        ref = toppra_torque(W, dyn, VMAX, AMAX, effort)
        if ref is not None:
            s["t_ratio"].append(tl.duration / ref.duration)
            tau_ref = _torque_samples(lambda ts, ref=ref: (ref(ts), ref(ts, 1), ref(ts, 2)), ref.duration, dyn)
            s["tv_ref"].append(int(np.sum(np.any(tau_ref > effort * (1 + 1e-9), axis=1))))
        if kind == "planner" or len(s["closed"]) < sims:
            n = robot.n
            t0 = time.perf_counter()
            gains = tracking_gains(robot, traj, np.r_[np.full(n, 1e4), np.full(n, 1e2)], 1.0)
            s["gms"].append((time.perf_counter() - t0) * 1e3)
            sign = np.where(np.arange(n) % 2, 1.0, -1.0)
            q0 = traj.start + 0.05 * sign
            _, Qc, _ = simulate(robot, traj, gains, q0=q0)
            _, Qo, _ = simulate(robot, traj, None, q0=q0)
            closed, open_ = np.linalg.norm(Qc[-1] - traj.end), np.linalg.norm(Qo[-1] - traj.end)
            s["closed"].append(closed)
            if np.isfinite(open_):
                s["track"].append(closed / open_)
            else:
                s["diverged"].append(1)  # the open-loop arm fell until the integration overflowed
    print("execution (issue 15): Franka limits, jerk = 10 x amax, torque/gains on the Panda's URDF inertias and efforts; medians [max]")
    print(
        f"{'paths':9} {'n':>4} {'jerk viol @1kHz':>18} {'jl/ruckig-stops':>16} {'jl/toppra(acc)':>15} {'p2p/ruckig':>11} {'jl ms':>6}"
        f" {'tau viol ours|toppra @2kHz':>27} {'tl/toppra(tau)':>15} {'tl ms':>6} {'closed/open':>12} {'gains ms':>8}"
    )

    def med(x, fmt=".3f"):
        return f"{np.median(x):{fmt}} [{np.max(x):{fmt}}]" if x else "-"

    for kind, s in stats.items():
        tau_viol = f"{sum(s['tv'])}|{sum(s['tv_ref'])} of {sum(s['samples']) * 2}" if s["tv"] else "-"
        tms = f"{np.median(s['tms']):.2f}" if s["tms"] else "-"
        gms = f"{np.median(s['gms']):.0f}" if s["gms"] else "-"
        print(
            f"{kind:9} {len(s['ms']):4d} {sum(s['jv']):6d} of {sum(s['samples']):<8d} {med(s['vs_ruckig']):>16} {med(s['vs_toppra']):>15}"
            f" {med(s['p2p'], '.4f'):>11} {np.median(s['ms']):6.2f} {tau_viol:>27} {med(s['t_ratio']):>15}"
            f" {tms:>6} {med(s['track'], '.1e'):>12}"
            f" {gms:>8}"
        )
        if s["closed"]:
            print(
                f"          closed-loop end error {med(s['closed'], '.1e')} rad over {len(s['closed'])} runs;"
                f" open loop diverged (inf error) in {len(s['diverged'])}, ratio over the others"
            )


if __name__ == "__main__":
    main()

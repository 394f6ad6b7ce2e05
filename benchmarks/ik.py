"""IK on random reachable targets: success and time per solve, armopt's methods beside the peers.

    python benchmarks/ik.py [--targets 1000] [--gradient-targets 200]

Targets: FK at ``panda_grasptarget`` of uniformly random joint vectors within the limits of the bench
Panda (fixed seed); tolerance 1e-4 m and 1e-3 rad. Every solution — armopt's and the peers' — is
re-checked here with armopt's FK against the same tolerances and the joint limits, so "success"
means the same thing for all. Peers, when installed (``pip install roboticstoolbox-python
pytracik``): roboticstoolbox-python's ``ik_LM`` (C++) and TRAC-IK (``pytracik``; it reads this
URDF's limits as zeros, so they are set explicitly). Also the bundled 6-DOF UR5e.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
from _common import BENCH, pin_to_one_core

import armopt
from armopt.assets import robot_paths
from armopt.ik import solve_batch
from armopt.ik.target import pose_errors
from armopt.transforms import matrix_to_pose

TOL_P, TOL_R = 1e-4, 1e-3


def _ok(robot, frame, Q, T) -> np.ndarray:
    ep, er = pose_errors(robot.fk(Q, frame), T)
    return (np.linalg.norm(ep, axis=1) <= TOL_P * 1.0001) & (np.linalg.norm(er, axis=1) <= TOL_R * 1.0001) & robot.within_limits(Q, 1e-9)


def _run(name, fn, targets, robot, frame):
    fn(targets[0])
    times, sols = [], []
    for T in targets:
        t0 = time.perf_counter()
        q = fn(T)
        times.append(time.perf_counter() - t0)
        sols.append(q if q is not None else np.full(robot.n, np.nan))
    Q = np.array(sols)
    ok = np.zeros(len(Q), dtype=bool)
    good = ~np.isnan(Q).any(axis=1)
    ok[good] = _ok(robot, frame, Q[good], np.asarray(targets)[good])
    t = np.array(times) * 1e3
    print(
        f"  {name:28} success {ok.mean() * 100:7.2f}%   median {np.median(t):7.3f} ms   p95 {np.percentile(t, 95):7.3f} ms   mean {t.mean():7.3f} ms"
    )
    return float(np.median(t))


def _bench(robot, frame, n_targets, n_gradient, peers: bool, urdf_path=None):
    rng = np.random.default_rng(2026)
    T = robot.fk(robot.random_configurations(n_targets, rng), frame)
    opts = armopt.IKOptions(position_tolerance=TOL_P, orientation_tolerance=TOL_R)
    med = {}
    for method, k in (("lm", n_targets), ("gauss_newton", n_targets), ("gradient", n_gradient)):
        med[method] = _run(
            f"armopt {method}",
            lambda t, m=method: (lambda r: r.q if r.success else None)(armopt.solve_ik(robot, t, frame, m, options=opts)),
            T[:k],
            robot,
            frame,
        )
    solve_batch(robot, T[:10], frame)
    t0 = time.perf_counter()
    b = solve_batch(robot, T, frame, options=opts)
    dt = time.perf_counter() - t0
    ok = _ok(robot, frame, b.q, T)
    print(f"  {'armopt solve_batch':28} success {ok.mean() * 100:7.2f}%   {len(T) / dt:9.0f} solves/s ({dt * 1e3:.0f} ms for {len(T)})")
    if not peers:
        return
    seed = (robot.lower + robot.upper) / 2
    try:
        import roboticstoolbox as rtb

        xml = open(urdf_path).read().replace("package://meshes/", f"file://{BENCH}/robots/panda_mbm/meshes/")
        with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as tmp:
            tmp.write(xml)
        ets = rtb.Robot.URDF(tmp.name).ets(end=frame)
        rtb_med = _run(
            "roboticstoolbox ik_LM (C++)",
            lambda t: (lambda s: s.q if s.success else None)(ets.ik_LM(t, q0=seed, ilimit=30, slimit=100, tol=1e-12, joint_limits=True)),
            T,
            robot,
            frame,
        )
        print(f"  → armopt lm / ik_LM median time: {med['lm'] / rtb_med:.2f}×")
    except Exception as exc:  # an optional peer: report, never fail the benchmark
        print(f"  roboticstoolbox unavailable: {type(exc).__name__}: {exc}")
    try:
        import pytracik

        solver = pytracik.TRAC_IK(robot.base_link, frame, open(urdf_path).read(), 0.005, 1e-5, pytracik.SolveType.Speed)
        pytracik.set_joint_limits(solver, robot.lower.tolist(), robot.upper.tolist())

        def trac(t):
            p, q = matrix_to_pose(t)
            out = pytracik.ik(solver, seed, *p, q[1], q[2], q[3], q[0])
            return out[1:] if len(out) == robot.n + 1 and out[0] > 0 else None

        tr_med = _run("TRAC-IK (pytracik, 5 ms)", trac, T, robot, frame)
        print(f"  → armopt lm / TRAC-IK median time: {med['lm'] / tr_med:.2f}×")
    except Exception as exc:
        print(f"  pytracik unavailable: {type(exc).__name__}: {exc}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--targets", type=int, default=1000)
    parser.add_argument("--gradient-targets", type=int, default=200, help="gradient descent is slow: fewer targets")
    args = parser.parse_args()
    pin_to_one_core()
    panda_dir = BENCH / "robots" / "panda_mbm"
    panda = armopt.load_robot(panda_dir / "panda.urdf", panda_dir / "panda.srdf", [panda_dir])
    print(f"armopt {armopt.__version__} IK, one core, tolerance {TOL_P} m / {TOL_R} rad")
    print(f"bench Panda ({args.targets} targets at panda_grasptarget):")
    _bench(panda, "panda_grasptarget", args.targets, args.gradient_targets, True, panda_dir / "panda.urdf")
    ur = armopt.load_robot(*robot_paths("ur5e"))
    print(f"bundled UR5e ({args.targets} targets at ur_tcp):")
    _bench(ur, "ur_tcp", args.targets, args.gradient_targets, False)


if __name__ == "__main__":
    main()

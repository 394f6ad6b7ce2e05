"""Benchmark helpers: one core, single-threaded BLAS, the bench folder beside the repo."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import armopt
from armopt.planner import exact_gap

REPO = Path(__file__).resolve().parent.parent
BENCH = REPO.parent / "shared" / "bench"
DEV_PROBLEMS = BENCH / "mbm" / "panda_dev"


def pin_to_one_core() -> None:
    """Run on a single core, as the figures in the issues are stated: every thread of the process
    pinned to the first core it may use, and BLAS limited to one thread. (numpy is imported before
    this module in every benchmark, so its OpenBLAS has already started a server thread per core:
    an environment variable set here came too late, and that thread, not pinned, took up to 100 ms
    of a Baxter plan on the other core.)"""
    threadpool_limits(1)
    if hasattr(os, "sched_setaffinity"):
        core = {sorted(os.sched_getaffinity(0))[0]}
        for task in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]:
            os.sched_setaffinity(int(task), core)


def problem_files(root: Path) -> list[Path]:
    files = sorted(Path(root).glob("**/*.json"))
    if not files:
        raise SystemExit(f"no problem files under {root}")
    return files


def selected_problems(root: Path, match: list[str], limit: int) -> list[Path]:
    """The problem files under ``root`` whose path contains one of ``match`` (all if empty), the
    first ``limit`` of each scene folder (all if 0)."""
    files = problem_files(root)
    if match:
        files = [f for f in files if any(m in str(f) for m in match)]
    if limit:
        per: dict[str, list[Path]] = {}
        for f in files:
            per.setdefault(f.parent.name, []).append(f)
        files = [f for fs in per.values() for f in fs[:limit]]
    return files


def verified(checker: armopt.CollisionChecker, problem, result, goal: str = "joints") -> bool:
    """A plan's success re-checked independently of the planner's own verdict: the exact
    continuous check of its waypoints and of its timed trajectory, its start, and a joint goal's
    end (an endpoint apart by less than the contact tolerance is checked at half its exact gap, as
    the planner does)."""
    if not result.success:
        return False
    gaps = [exact_gap(checker, q) for q in (problem.start, result.waypoints[-1])]
    tol = min(armopt.collision.CONTACT_TOLERANCE, 0.5 * min(gaps))
    return bool(
        checker.check_path(result.waypoints, tolerance=tol).collision_free
        and checker.check_trajectory(result.trajectory, tolerance=tol).collision_free
        and np.max(np.abs(result.waypoints[0] - problem.start)) <= 1e-6
        and (goal != "joints" or np.max(np.abs(result.waypoints[-1] - problem.goal_joints)) <= 1e-3)
    )

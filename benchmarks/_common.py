"""Benchmark helpers: one core, single-threaded BLAS, the bench folder beside the repo."""

from __future__ import annotations

import os
from pathlib import Path

from threadpoolctl import threadpool_limits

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

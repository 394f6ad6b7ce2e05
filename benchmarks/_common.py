"""Benchmark helpers: one core, single-threaded BLAS, the bench folder beside the repo."""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
BENCH = REPO.parent / "shared" / "bench"
DEV_PROBLEMS = BENCH / "mbm" / "panda_dev"


def pin_to_one_core() -> None:
    """Run on a single core, as the figures in the issues are stated."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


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

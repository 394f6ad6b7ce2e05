"""Shared fixtures. The benchmark robot and problems live in ``../shared/bench`` beside the repo."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import armopt
from armopt.assets import robot_paths

REPO = Path(__file__).resolve().parent.parent
BENCH = REPO.parent / "shared" / "bench"
PANDA_DIR = BENCH / "robots" / "panda_mbm"
DEV_PROBLEMS = BENCH / "mbm" / "panda_dev"


def need_bench() -> None:
    if not (PANDA_DIR / "panda.urdf").is_file():
        pytest.skip(f"benchmark data not found at {BENCH} (shared/ must sit beside the repository)")


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """Compile (or load from numba's cache) every kernel once, before the first test: a fresh clone
    has no numba cache, and no test's time limit should be spent compiling."""
    from armopt.kernels import warm_up

    warm_up()


@pytest.fixture(scope="session")
def panda() -> armopt.Robot:
    need_bench()
    return armopt.load_robot(PANDA_DIR / "panda.urdf", PANDA_DIR / "panda.srdf", [PANDA_DIR])


@pytest.fixture(scope="session")
def iiwa() -> armopt.Robot:
    return armopt.load_robot(*robot_paths("iiwa14"))


@pytest.fixture(scope="session")
def ur5e() -> armopt.Robot:
    return armopt.load_robot(*robot_paths("ur5e"))


@pytest.fixture(scope="session")
def dev_problem_files() -> list[Path]:
    need_bench()
    files = sorted(DEV_PROBLEMS.glob("*/*.json"))
    assert len(files) == 70, f"expected the 70 dev problems, found {len(files)}"
    return files


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


SLIDER_URDF = """<?xml version="1.0"?>
<robot name="slider">
  <link name="world_link"/>
  <link name="carriage">
    <collision><geometry><box size="{bx} {by} {bz}"/></geometry></collision>
  </link>
  <joint name="x" type="prismatic">
    <parent link="world_link"/><child link="carriage"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" velocity="1" effort="1"/>
  </joint>
</robot>
"""


def slider(size=(0.2, 0.2, 0.2)) -> armopt.Robot:
    """A box that slides along world x: distances to it have closed forms."""
    return armopt.Robot.from_urdf_string(SLIDER_URDF.format(bx=size[0], by=size[1], bz=size[2]))

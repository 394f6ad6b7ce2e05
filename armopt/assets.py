"""The robots and scenes armopt ships: ``assets/`` at the repository root, installed with the
wheel as the package ``armopt_assets`` (so ``pip install armopt`` has them too)."""

from __future__ import annotations

import os
from pathlib import Path

import armopt_assets

from armopt.errors import UnknownNameError

#: Override with the ARMOPT_ASSETS environment variable.
ASSETS_DIR = Path(os.environ.get("ARMOPT_ASSETS", Path(armopt_assets.__file__).resolve().parent))
DEFAULT_ROBOT = "iiwa14"
DEFAULT_SCENE = "table"


def robot_paths(name: str = DEFAULT_ROBOT) -> tuple[Path, Path]:
    """(URDF, SRDF) of a bundled robot."""
    names = bundled_robots()
    if name not in names:
        raise UnknownNameError("bundled robot", name, names)
    folder = ASSETS_DIR / "robots" / name
    return folder / f"{name}.urdf", folder / f"{name}.srdf"


def scene_path(name: str = DEFAULT_SCENE) -> Path:
    """A bundled example problem (bench format)."""
    names = bundled_scenes()
    if name not in names:
        raise UnknownNameError("bundled scene", name, names)
    return ASSETS_DIR / "scenes" / f"{name}.json"


def bundled_robots() -> list[str]:
    root = ASSETS_DIR / "robots"
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.urdf").is_file()) if root.is_dir() else []


def bundled_scenes() -> list[str]:
    root = ASSETS_DIR / "scenes"
    return sorted(p.stem for p in root.glob("*.json")) if root.is_dir() else []

"""The wheel is a real package: the bundled robots and scenes, the server and py.typed are in it."""

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_wheel_carries_the_bundled_robots_scenes_and_server(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(REPO)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("armopt-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for robot in ("iiwa14", "ur5e"):
        assert f"armopt_assets/robots/{robot}/{robot}.urdf" in names and f"armopt_assets/robots/{robot}/{robot}.srdf" in names
    assert {"armopt_assets/scenes/table.json", "armopt_assets/scenes/shelf.json", "armopt/py.typed"} <= names
    assert "armopt_server/app.py" in names and "armopt/collision/robot_geometry.py" in names
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)

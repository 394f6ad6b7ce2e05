"""The code is linted, formatted and type-checked: ruff and mypy, as configured in pyproject.toml."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("args", [("ruff", "check", "."), ("ruff", "format", "--check", ".")], ids=["ruff-check", "ruff-format"])
def test_ruff(args):
    out = _run(*args)
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy():
    out = _run("mypy")
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr

"""The armopt command, run as a user would."""

import subprocess
import sys

from armopt.assets import scene_path
from tests.conftest import BENCH, need_bench


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "armopt.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_demo_prints_collision_figures():
    r = _run("demo", "--repeats", "2")
    assert r.returncode == 0, r.stderr
    assert "min distance" in r.stdout and "collides on segment" in r.stdout


def test_plan_a_problem_file_here():
    r = _run("plan", str(scene_path("ur5e_table")))
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("success") and "trajectory duration" in r.stdout


def test_plan_reports_bad_files_with_exit_code_2(tmp_path):
    bad = tmp_path / "p.json"
    bad.write_text('{"start": [0]}')
    r = _run("plan", str(bad))
    assert r.returncode == 2 and "armopt: error:" in r.stderr and "goal" in r.stderr


def test_bad_numbers_on_the_command_line_are_usage_errors():
    for args in (("demo", "--waypoints", "-5"), ("demo", "--repeats", "0"), ("serve", "--port", "99999"), ("serve", "--workers", "0")):
        r = _run(*args, timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr and "must be" in r.stderr, (args, r.stderr)


def test_register_says_when_its_files_cannot_be_read(tmp_path):
    r = _run("register", "x", str(tmp_path / "missing.urdf"), "--server", "http://127.0.0.1:9", timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "cannot read robot file" in r.stderr, r.stderr


def test_plan_and_view_take_the_bench_root(tmp_path):
    """A problem file copied away from its bench folder plans with --root; without it, the error
    names the option."""
    need_bench()
    problem = sorted((BENCH / "mbm" / "panda_dev").glob("*/*.json"))[0]
    copy = tmp_path / "p.json"
    copy.write_text(problem.read_text())
    r = _run("plan", str(copy), timeout=300)
    assert r.returncode == 2 and "--root" in r.stderr, r.stderr
    r = _run("plan", str(copy), "--root", str(BENCH), timeout=300)
    assert r.returncode == 0 and "success" in r.stdout, r.stdout + r.stderr
    r = _run("plan", str(copy), "--root", str(BENCH), "--server", "http://127.0.0.1:9", timeout=60)
    assert r.returncode == 2 and "--root is for planning here" in r.stderr, r.stderr

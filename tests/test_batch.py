"""Batch planning (armopt.plan_many, ``armopt batch``) and determinism: the same problem gives
bit-identical waypoints in any process, after any number of earlier plans and collision queries,
on any backend."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import armopt
from armopt.batch import plan_many, plan_one
from tests.conftest import BENCH, DEV_PROBLEMS, need_bench

#: One problem per dev scene, and the problem planned first and last.
SAMPLE = [
    "bookshelf_small/0002",
    "bookshelf_tall/0005",
    "bookshelf_thin/0007",
    "box/0004",
    "cage/0003",
    "table_pick/0006",
    "table_under_pick/0001",
]


def _files(names=SAMPLE):
    """The problem files, as resolved paths (plan_many reports problems by their resolved path)."""
    need_bench()
    return [str((DEV_PROBLEMS / f"{n}.json").resolve()) for n in names]


#: A wall-clock budget no loaded machine reaches: a plan cut short by its time limit (the default
#: 10 s, e.g. while this process compiles the kernels on a cold cache) is not reproducible.
UNHURRIED = armopt.PlanOptions(time_limit=300.0)


def _bytes(record: dict) -> bytes:
    """The deterministic part of a result: waypoints and the timed trajectory, as float64 bytes."""
    traj = record["trajectory"] or {}
    parts = [np.asarray(record["waypoints"], dtype=np.float64).tobytes()]
    parts += [np.asarray(traj.get(k, []), dtype=np.float64).tobytes() for k in ("breaks", "coefficients")]
    return b"|".join(parts)


@pytest.fixture(scope="module")
def reference() -> dict[str, bytes]:
    """Every sample problem planned once in this process, before anything else below."""
    return {f: _bytes(plan_one(f, options=UNHURRIED)) for f in _files()}


def test_same_problem_same_bytes_after_many_other_plans_and_queries(reference):
    first = _files()[0]
    rng = np.random.default_rng(7)
    others = sorted(DEV_PROBLEMS.glob("*/*.json"))[::5]
    for f in others:  # other plans, on other scenes, with both goal kinds, and ~400 collision queries
        plan_one(str(f), goal="pose" if f.stem.endswith("3") else "joints")
        p = armopt.load_problem(f)
        checker = armopt.CollisionChecker(p.robot, p.scene)
        for q in p.robot.random_configurations(10, rng):
            checker.min_distance(q)
            checker.distances(q, 0.2)
            checker.check_path(np.linspace(p.start, q, 4))
    assert _bytes(plan_one(first, options=UNHURRIED)) == reference[first]


def test_same_bytes_in_a_fresh_process(reference):
    first = _files()[0]
    code = (
        "import sys, json, armopt; from armopt.batch import plan_one; "
        "print(json.dumps(plan_one(sys.argv[1], options=armopt.PlanOptions(time_limit=300.0))))"
    )
    out = subprocess.run([sys.executable, "-c", code, first], capture_output=True, text=True, timeout=300, check=True)
    assert _bytes(json.loads(out.stdout)) == reference[first]


def test_plan_many_on_processes_survives_a_killed_worker_and_gives_every_result_once_and_identical(reference):
    files = _files()
    seen, killed = {}, None
    for r in plan_many(files, workers=2, backend="processes", options=UNHURRIED):
        assert r.problem not in seen
        seen[r.problem] = r
        assert r.record["problem"] == r.problem and r.elapsed >= 0
        if killed is None:  # kill -9 the process that answered first: the pool is started again
            killed = r.record["worker"]["pid"]
            os.kill(killed, signal.SIGKILL)
    assert set(seen) == set(reference)
    for key, r in seen.items():
        assert r.success, r.record["message"]
        assert _bytes(r.record) == reference[key], key
        assert r.plan_result().waypoints.shape[1] == 7
    retried = [r for r in seen.values() if r.record["attempts"] > 1]
    assert retried and all(r.record["worker"]["pid"] != killed for r in retried)


def test_plan_many_rejects_bad_arguments_and_reports_unreadable_problems(tmp_path):
    with pytest.raises(armopt.InvalidInputError, match="backend"):
        list(plan_many(["x.json"], backend="threads"))
    with pytest.raises(armopt.InvalidInputError, match="workers"):
        list(plan_many(["x.json"], workers=0))
    with pytest.raises(armopt.InvalidInputError, match="goal"):
        list(plan_many(["x.json"], goal="pos"))
    assert list(plan_many([])) == []
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    rec = plan_one(str(bad))
    assert rec["status"] == "error" and rec["error"]["type"] == "ProblemFileError" and "cannot read problem" in rec["message"]


def _default_sigint() -> None:
    # A shell that runs the tests in the background without job control (nohup bash -c '... &')
    # starts them with SIGINT ignored, which a child inherits: Ctrl-C would then not reach the batch.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _batch(args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "armopt.cli", "batch", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
        **kw,
    )


def test_cli_batch_resumes_after_an_interrupt_without_planning_a_problem_twice(tmp_path, reference):
    need_bench()
    folder = tmp_path / "problems"
    for copy in ("a", "b", "c"):  # 21 problems: a folder argument means every *.json under it
        for name in SAMPLE:
            (folder / copy / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / copy / f"{name}.json").write_text((DEV_PROBLEMS / f"{name}.json").read_text())
    (folder / "broken.json").write_text('{"start": [0]}')
    out = tmp_path / "results.jsonl"
    proc = _batch([str(folder), "--out", str(out), "--workers", "2", "--root", str(BENCH)])
    deadline = time.monotonic() + 240
    while (not out.is_file() or out.read_text().count("\n") < 2) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    first = [json.loads(line) for line in out.read_text().splitlines()]
    assert proc.returncode == 130, err
    assert "run the same command again" in err and 2 <= len(first) < 22
    with open(out, "a") as f:
        f.write('{"problem": "cut short')  # as if killed mid-line
    proc = _batch([str(folder), "--out", str(out), "--workers", "2", "--root", str(BENCH)])
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err  # the broken problem failed
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(lines) == 22 and len({r["problem"] for r in lines}) == 22  # every problem exactly once
    assert f"{len(first)} of 22 problems already in" in err and f"planned {22 - len(first)} problems" in err
    assert "22/22 in" in err and "21 succeeded, 1 failed (error: 1)" in err and "problems/s" in err
    for r in lines:
        if r["status"] == "error":
            assert r["problem"].endswith("broken.json") and "goal" in r["message"]
        else:
            rel = os.path.relpath(r["problem"], folder).split(os.sep, 1)[1]
            assert _bytes(r) == reference[str((DEV_PROBLEMS / rel).resolve())], rel

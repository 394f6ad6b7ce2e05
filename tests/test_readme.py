"""The README's first Python example runs as written and is under 15 lines."""

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_first_example_runs_as_written(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    first = blocks[0]
    assert len(first.strip().splitlines()) < 15
    exec(compile(first, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert out.startswith("True success")


def test_readme_names_the_ci_test_command():
    ci = (README.parent / ".ci" / "run").read_text()
    command = ".venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest -q"
    assert command in README.read_text() and command in ci


def test_your_robot_example_runs_as_written(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    (block,) = [b for b in blocks if "example-robot-data" in b]
    exec(compile(block, "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("wrist_3_link") and out[1].startswith("True success")

"""README's "Using the planner from Python" example runs as written and reaches its goal."""

from __future__ import annotations

import re
import subprocess
import sys

from tests.test_e2e import ROOT, env


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- PLANNER-EXAMPLE -->\n```python\n(.*?)```\n<!-- /PLANNER-EXAMPLE -->", text, re.S)
    assert block is not None, "README.md has no PLANNER-EXAMPLE block"
    return block.group(1)


def test_the_planner_example_runs_and_reaches_its_goal(tmp_path):
    """The README's code, run as a script in a fresh process: it prints the flange's final error, under 1 mm and
    0.01 rad (the arm starts 0.344 m and 0.785 rad away)."""
    script = tmp_path / "example.py"
    script.write_text(readme_example())
    got = subprocess.run([sys.executable, str(script)], env=env(), cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert got.returncode == 0, got.stderr
    m = re.fullmatch(r"error ([0-9.]+) mm, ([0-9.]+) rad\n", got.stdout)
    assert m is not None, got.stdout
    assert float(m.group(1)) < 1.0 and float(m.group(2)) < 0.01

"""The paper's constraint scenarios (simppi-scenario) in lockstep over localhost: each prints its PASS lines."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.test_e2e import ROOT, env

# lockstep runs only: README's test command runs these two at a time (pyproject.toml, markers)
pytestmark = pytest.mark.lockstep


@pytest.mark.parametrize("name", ["joint_limit_yaw", "workspace_boundary", "self_collision", "local_minimum"])
def test_scenario_passes_in_lockstep(name, tmp_path):
    """The scenario's pass criteria hold (exit code 0, every PASS line, no FAIL line)."""
    out = tmp_path / f"{name}.json"
    # --no-comparison: local_minimum's second run (fixed dt2) is reported, not a pass criterion, and took half of
    # this test's 6 minutes on a 2-core machine; test_the_comparison_run_is_reported covers it
    proc = subprocess.run([sys.executable, "-m", "harness.scenarios", name, "--device", "cpu", "--json", str(out),
                           "--no-comparison"], env=env(), cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"RESULT {name}: PASS" in proc.stdout and "FAIL" not in proc.stdout
    result = json.loads(out.read_text())
    assert result["passed"] and all(c["passed"] in (True, None) for c in result["checks"])
    assert result["summary"]["aborted"] is None and result["summary"]["robot"]["deadline_misses"] == 0


def test_the_comparison_run_is_reported():
    """local_minimum's second run (fixed dt2 = 0.02 s) is run with the same overrides plus its own, checked by the
    scenario's own checks and reported, not counted in the result (a 1 s run each: the path, not the outcome)."""
    from harness.scenarios import format_result, run_scenario

    result = run_scenario("local_minimum", "lockstep", "cpu", [], duration_s=1.0)
    comp = result["comparison"]
    assert comp["overrides"] == ['horizon.mode="fixed"', "horizon.fixed_dt2_s=0.02"]
    assert comp["summary"]["robot"]["ticks"] == result["summary"]["robot"]["ticks"] == 1000
    assert [c["name"] for c in comp["checks"]] == [c["name"] for c in result["checks"]]
    text = format_result(result)
    assert "-- also run with fixed dt2 = 0.02 s (reported, not a pass criterion):" in text
    assert text.rstrip().endswith(f"RESULT local_minimum: {'PASS' if result['passed'] else 'FAIL'}")


def test_unknown_scenario_is_refused():
    """An unknown name fails with the list of scenarios, before anything runs."""
    proc = subprocess.run([sys.executable, "-m", "harness.scenarios", "no_such"], env=env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "local_minimum" in proc.stderr


# The check each constraint scenario fails on with its own cost term off (harness.scenarios.own_term_off).
FAILS_ON = {"joint_limit_yaw": "closest approach beyond twice the guard's margin",
            "self_collision": "no contact between robot links at any tick",
            "workspace_boundary": "manipulability >= 0.02 at every tick"}
# The runs with the term off stop once past where the full run first fails that check (full runs, dev machine,
# 2026-12-25: a joint 0.02 rad from its limit at 9.310 s of 19; a self-contact at 1.859 s of 8; manipulability
# below 0.02 at 2.061 s of 12): the rest of the run only repeats the failure.
OFF_DURATION_S = {"joint_limit_yaw": 11.0, "self_collision": 4.0, "workspace_boundary": 7.0}


@pytest.mark.parametrize("name", sorted(FAILS_ON))
def test_scenario_fails_with_its_own_cost_term_off(name):
    """With its own cost term off, each constraint scenario FAILS, on its constraint's check: the robot's joint
    guard (or anything else) alone does not meet the pass line, so the scenario tests that term (over the part of
    the run where it first fails: OFF_DURATION_S). The runs with the term on are test_scenario_passes_in_lockstep."""
    from harness.scenarios import own_term_off, run_scenario

    result = run_scenario(name, "lockstep", "cpu", own_term_off(name), comparison=False,
                          duration_s=OFF_DURATION_S[name])
    assert not result["passed"]
    check = [c for c in result["checks"] if c["name"].startswith(FAILS_ON[name])]
    assert len(check) == 1 and check[0]["passed"] is False, result["checks"]

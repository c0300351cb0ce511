"""The robot against a hostile solver (harness/hostile_solver.py; issue 24 item 1): whatever the solver sends, the
envelope keeps every joint inside its position limit and under its speed limit, and no two links of the arm touch.
The solver is a real process on the real wire; the robot is simppi-robot in lockstep on its MuJoCo plant, for
both arms."""

from __future__ import annotations

import numpy as np
import pytest

from harness.hostile_solver import POLICIES, make_policy, run_robot_against, self_colliding_q
from shared.arms import build_arm, process_arms
from shared.config import load_config
from tests.test_e2e import env

pytestmark = pytest.mark.lockstep

ARMS = process_arms()  # every shipped arm the two processes run
DURATION_S = 2.0

@pytest.mark.parametrize("arm", ARMS)
@pytest.mark.parametrize("policy", POLICIES)
def test_nothing_a_solver_sends_takes_the_arm_past_a_limit_or_into_itself(policy, arm, tmp_path):
    """0 ticks past a position limit, 0 ticks over a joint's speed limit, 0 ticks with two links in contact: the
    joint guard planning with the torque state (robot_side/safety.py) and the self-distance brake
    (robot_side/self_guard.py). The robot either ran its whole duration (exit 0, or 3 once it braked) or, given no
    valid first answer ("nan": the decode rejects every one), refused to start (exit 5) without a tick. Before
    both (dev, 2026-12-25), 8 of these 14 runs got through: FR3 "limits" 864 ticks past a limit, 117 over speed,
    1439 in self-contact; the joint guard alone left 7 (every one after a first self-contact)."""
    # "nan": no answer is ever valid, so the robot waits out its start-up timeout: 5 s here, not 120
    extra = ("robot.startup_timeout_s=5.0",) if policy == "nan" else ()
    r = run_robot_against(policy, arm, DURATION_S, tmp_path, extra, env=env())
    if policy == "nan":
        assert r["exit"] == 5 and r["ticks"] == 0, r["exit"]
        return
    assert r["exit"] in (0, 3) and r["ticks"] == int(DURATION_S * 1000), (r["exit"], r["summary"].get("aborted"))
    report = (f"{policy} on the {arm}: {r['ticks_past_limit']} ticks past a limit, {r['ticks_over_speed']} over "
              f"speed, {r['contact_ticks']} with a self-contact")
    assert r["contact_ticks"] == 0, report + f", {r['summary']['robot']['self_brakes']} self brakes"
    assert r["summary"]["joint_limit_violations"] == 0 and r["ticks_past_limit"] == 0, report
    assert r["ticks_over_speed"] == 0, report
    assert r["summary"]["robot"]["self_brake"]  # the brake was on (not a run that happened to stay clear)


def test_without_the_self_distance_brake_the_hostile_solver_gets_through(tmp_path):
    """The check above fails with its feature off: ``safety.self_brake = false``, and the FR3 under "limits" folds
    into itself (1439 contact ticks of 2000 on dev, 2026-12-25)."""
    r = run_robot_against("limits", "fr3", DURATION_S, tmp_path, ("safety.self_brake=false",), env=env())
    assert r["ticks"] == int(DURATION_S * 1000) and not r["summary"]["robot"]["self_brake"]
    assert r["contact_ticks"] > 100, r["contact_ticks"]


def test_the_policies_send_what_they_say(rng):
    """Each policy's answer, on random states: toward the nearer / farther limit, constant, flipping every
    FLIP_EVERY states, toward the target, 1e308, NaN; the self-colliding target is inside the limits."""
    model = build_arm(load_config().model)
    lo, hi = model.limits.lower_rad, model.limits.upper_rad
    q = rng.uniform(lo, hi)
    dq = rng.standard_normal(7)
    nearer_upper = hi - q < q - lo
    a = 1000.0
    np.testing.assert_array_equal(make_policy("limits", a, lo, hi)(q, q, dq, 0), np.where(nearer_upper, a, -a))
    np.testing.assert_array_equal(make_policy("far", a, lo, hi)(q, q, dq, 0), np.where(nearer_upper, -a, a))
    assert np.all(make_policy("speed", a, lo, hi)(q, q, dq, 5) == a)
    osc = make_policy("oscillate", a, lo, hi)
    assert np.all(osc(q, q, dq, 0) == a) and np.all(osc(q, q, dq, 40) == -a) and np.all(osc(q, q, dq, 80) == a)
    target = self_colliding_q("fr3")
    assert np.all(target >= lo) and np.all(target <= hi)
    np.testing.assert_array_equal(make_policy("self", a, lo, hi, target)(q, q, dq, 0), a * np.sign(target - q))
    assert np.all(make_policy("huge", a, lo, hi)(q, q, dq, 0) == 1e308)
    assert np.all(np.isnan(make_policy("nan", a, lo, hi)(q, q, dq, 0)))
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("gentle", a, lo, hi)

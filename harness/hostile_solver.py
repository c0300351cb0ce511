"""A hostile solver: the real wire, and the worst commands a solver could send (issue 24 item 1).

It serves like harness.stub_solver (a ZeroMQ ROUTER, shared.protocol's decode and encode, every valid state answered
at once), but each answer is chosen to break the arm, whatever the robot's envelope does about it:

    limits     every joint at full acceleration toward its nearer position limit
    far        every joint at full acceleration toward its farther limit (the longest run-up: the highest speeds)
    speed      every joint at +full acceleration, for ever (the speed limit, then the upper limits)
    oscillate  every joint at +-full acceleration, the sign flipped every 40 states (as fast as the arm can swing)
    self       full acceleration toward a self-colliding configuration of the arm (found at start: the first of
               seeded random configurations inside the limits in which MuJoCo reports two links in contact)
    huge       1e308 on every joint: finite, so the wire carries it; the envelope must clamp it
    nan        NaN on every joint: the robot's decode rejects it (counted), so the robot is left without commands

"Full" is ``--accel`` (1000 rad/s^2 by default: the largest ddq the config accepts anywhere).

    python -m harness.hostile_solver --policy limits --endpoint tcp://127.0.0.1:* [--arm fr3]

prints ``endpoint ENDPOINT`` once bound (and ``target q ...`` for ``self``), then serves until SIGTERM / SIGINT.
tests/test_hostile_solver.py runs the robot against each policy, for each arm, and counts what got through.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from harness.stub_solver import serve
from shared.config import ServerConfig
from shared.keystore import solver_curve

POLICIES = ("limits", "far", "speed", "oscillate", "self", "huge", "nan")
FLIP_EVERY = 40  # states between the sign flips of "oscillate"


def self_colliding_q(arm: str, seed: int = 0, tries: int = 20000) -> np.ndarray:
    """The first configuration inside ``arm``'s limits (uniform, seeded) in which MuJoCo's model of the arm has two
    links in contact."""
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms import build_arm
    from shared.config import load_config

    cfg = load_config(overrides=[f'model.robot="{arm}"'])
    model = build_arm(cfg.model)
    plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s)
    lim = model.limits
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        q = rng.uniform(lim.lower_rad, lim.upper_rad)
        plant.reset(q)
        if plant.contact_counts()[0]:
            return q
    raise RuntimeError(f"no self-colliding configuration of {arm!r} in {tries} random tries")


def make_policy(name: str, accel: float, lower: np.ndarray, upper: np.ndarray, target: np.ndarray | None = None):
    """The answer ``policy(q0, q, dq, k)`` of policy ``name`` (POLICIES)."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)

    def limits(q0, q, dq, k):
        return np.where(upper - q < q - lower, accel, -accel)

    def far(q0, q, dq, k):
        return np.where(upper - q < q - lower, -accel, accel)

    def speed(q0, q, dq, k):
        return np.full(len(q), accel)

    def oscillate(q0, q, dq, k):
        return np.full(len(q), accel if (k // FLIP_EVERY) % 2 == 0 else -accel)

    def toward_self(q0, q, dq, k):
        return accel * np.sign(target - q)

    def huge(q0, q, dq, k):
        return np.full(len(q), 1e308)

    def nan(q0, q, dq, k):
        return np.full(len(q), np.nan)

    table = {"limits": limits, "far": far, "speed": speed, "oscillate": oscillate, "self": toward_self,
             "huge": huge, "nan": nan}
    if name not in table:
        raise ValueError(f"unknown policy {name!r}: expected one of {', '.join(POLICIES)}")
    if name == "self" and target is None:
        raise ValueError("policy 'self' needs a target configuration")
    return table[name]


def run_robot_against(policy: str, arm: str, duration_s: float, workdir, overrides: tuple[str, ...] = (),
                      env: dict | None = None) -> dict:
    """simppi-robot in lockstep on its MuJoCo plant for ``duration_s`` against this solver with ``policy``, both as
    subprocesses; ``overrides``: the robot's --set lines. Returns {"exit", "summary", "ticks", "ticks_past_limit",
    "ticks_over_speed", "contact_ticks", "brake_events"}: the counts from the robot's own summary and its trace
    (q, dq per tick against the arm's position and speed limits)."""
    import json
    import subprocess
    from pathlib import Path

    from shared.arms import build_arm
    from shared.config import load_config

    workdir = Path(workdir)
    solver = subprocess.Popen([sys.executable, "-m", "harness.hostile_solver", "--policy", policy, "--arm", arm],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out, trace = workdir / f"hostile_{policy}_{arm}.json", workdir / f"hostile_{policy}_{arm}.npz"
    try:
        line = solver.stdout.readline()
        while line.startswith("target q"):
            line = solver.stdout.readline()
        if not line.startswith("endpoint "):
            raise RuntimeError(f"the hostile solver did not start: {line!r}")
        sets = [f'model.robot="{arm}"', *overrides]
        robot = subprocess.run([sys.executable, "-m", "robot_side.cli", "--endpoint", line.split()[1], "--mode",
                                "lockstep", "--duration", str(duration_s), "--json", str(out), "--trace", str(trace),
                                "--quiet", *[a for o in sets for a in ("--set", o)]], env=env, capture_output=True,
                               text=True, timeout=600)
    finally:
        solver.terminate()
        solver.communicate(timeout=30)
    if not out.exists():
        raise RuntimeError(f"the robot wrote no summary (exit {robot.returncode}): {robot.stderr[-2000:]}")
    summary = json.loads(out.read_text())
    lim = build_arm(load_config(overrides=sets).model).limits
    q = dq = np.zeros((0, len(lim.lower_rad)))
    if trace.exists():
        with np.load(trace) as f:
            if "q" in f.files:  # (a robot that never got a valid first answer ran no tick: an empty trace)
                q, dq = f["q"], f["dq"]
    return {"exit": robot.returncode, "summary": summary, "ticks": int(len(q)),
            "ticks_past_limit": int(np.sum(np.any((q < lim.lower_rad) | (q > lim.upper_rad), axis=1))),
            "ticks_over_speed": int(np.sum(np.any(np.abs(dq) > lim.dq_max_rad_s, axis=1))),
            "contact_ticks": int(summary["contact_ticks"]), "brake_events": int(summary["robot"]["brake_events"])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, choices=POLICIES)
    p.add_argument("--endpoint", default="tcp://127.0.0.1:*")
    p.add_argument("--arm", default="fr3", help="the arm the robot drives (its limits and, for 'self', its model)")
    p.add_argument("--accel", type=float, default=1000.0, help="the magnitude of every answer [rad/s^2]")
    p.add_argument("--seed", type=int, default=0, help="for 'self': the seed of the search for a colliding pose")
    a = p.parse_args(argv)
    from shared.arms import build_arm
    from shared.config import load_config

    model = build_arm(load_config(overrides=[f'model.robot="{a.arm}"']).model)
    target = None
    if a.policy == "self":
        target = self_colliding_q(a.arm, a.seed)
        print("target q " + " ".join(f"{v:.4f}" for v in target), flush=True)
    policy = make_policy(a.policy, a.accel, model.limits.lower_rad, model.limits.upper_rad, target)
    return serve(a.endpoint, model.dof, policy=policy, curve=solver_curve(ServerConfig()))  # CURVE, as simppi-solver


if __name__ == "__main__":
    sys.exit(main())

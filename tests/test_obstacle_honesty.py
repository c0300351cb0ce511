"""Obstacles that cannot be physically honest (issue 24, item 6): each attack, then what held.

The plant's obstacles are MuJoCo mocap bodies: kinematic, of unbounded force. One spawned inside the arm is pushed
out of it at once, one that sweeps into the arm keeps pushing it, past its joint limits and speeds whatever the
envelope does. So: an obstacle placed inside the arm's link spheres (the collision cost's, shared.arm_clearance) is
refused with the reason ``inside_arm``, over the live endpoint and in a scene file at start; one faster than
MAX_SPEED_M_S is refused ``too_fast``; and one that touches the arm stops there (plant.stop_obstacles_on_contact)
while the arm brakes (safety.contact_brake). The end-to-end cases run a real robot and solver as processes on
127.0.0.1; the sweep runs RobotLoop in lockstep over an in-process planner (deterministic), each feature on and off.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from robot_side.goal_client import GoalClient
from shared.arm_clearance import ArmClearance, signed_distances
from shared.config import load_config
from shared.goals import Goal, GoalSchedule
from shared.arms.fr3 import READY_Q, FR3
from shared.world import COL_VEL, KINDS, MAX_SPEED_M_S, World, WorldReject, obstacle
from tests.conftest import free_tcp_port
from tests.test_e2e import ROOT, env
from tests.test_world import random_obstacle

OUT = np.array([0.0, 1.0, 0.0])  # out of the arm's x-z plane at the ready pose (joint 1 at 0)
SWEEP_SPEED = 1.5  # m/s: below the 2 m/s bound
FAST = ["mppi.samples=16", "mppi.steps=8", "mppi.coarse_steps=2"]


@pytest.fixture(scope="module")
def clearance() -> ArmClearance:
    return ArmClearance("fr3")


def _ready_goal() -> tuple[list[float], list[float]]:
    """The flange pose at the ready pose (the start): a goal that keeps the arm where it starts."""
    from robot_side.tracking import FrameKinematics

    rot, pos = FrameKinematics(FR3()).pose(np.array(READY_Q))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).reshape(9))
    return pos.tolist(), quat.tolist()


def _link4(clearance: ArmClearance) -> np.ndarray:
    """The centre of link 4's first sphere at the ready pose."""
    centres, _ = clearance.spheres_at(READY_Q)
    return centres[clearance.link.index("panda_link4")].copy()


def _sphere(oid: int, position, radius: float = 0.03, velocity=(0.0, 0.0, 0.0)) -> dict:
    return {"id": oid, "kind": "sphere", "position": [float(v) for v in position], "radius": radius,
            "velocity": [float(v) for v in velocity]}


def _beside(clearance: ArmClearance, gap_m: float, oid: int = 1) -> dict:
    """A sphere beside link 4 (along OUT) whose clearance from the arm's spheres at the ready pose is ``gap_m``
    (bisection, to 1 um)."""
    c, lo, hi = _link4(clearance), 0.0, 0.5
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        d, _ = clearance.nearest(obstacle(_sphere(oid, c + mid * OUT)), READY_Q)
        lo, hi = (mid, hi) if d < gap_m else (lo, mid)
    return _sphere(oid, c + hi * OUT)


# -- the geometry is the collision cost's ---------------------------------------------------------------------------


def test_signed_distances_and_spheres_are_the_collision_costs(clearance, rng):
    """The distances equal the NumPy twin of the cost's kernels (solver_side.reference.obstacle_distance) for every
    kind, and the spheres are where shared.link_spheres.world_spheres puts the plant file's (the cost's file)."""
    from shared.link_spheres import load_link_spheres, plant_spheres_path, world_spheres
    from solver_side import reference as ref

    centres, radii = rng.uniform(-0.8, 0.8, (50, 3)), rng.uniform(0.01, 0.1, 50)
    for k in range(30):
        ob = random_obstacle(rng, k, KINDS[k % 3])  # every kind, ten times
        expect = ref.obstacle_distance(centres, radii, ob.kind, np.asarray(ob.position), np.asarray(ob.quaternion),
                                       np.asarray(ob.size))
        np.testing.assert_allclose(signed_distances(centres, radii, ob), expect, rtol=0, atol=1e-12)
    model = clearance.model
    spheres = load_link_spheres("fr3", path=plant_spheres_path("fr3"), model=model)
    lim = FR3().limits
    for q in rng.uniform(lim.lower_rad, lim.upper_rad, (4, 7)):
        expect, r = world_spheres(spheres, model, model.createData(), q)
        got, got_r = clearance.spheres_at(q)
        np.testing.assert_allclose(got, expect, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got_r, r)


# -- the world refuses a placing whole ------------------------------------------------------------------------------


def test_a_refused_placing_changes_nothing_and_a_velocity_change_is_not_a_placing(clearance):
    """World.add / move with the inside-the-arm check: refused whole (rows, count, rev as before), a move that
    gives only a velocity is not tested; World.stop stops a moving obstacle where it is, a resting one not."""
    world = World()
    check = lambda ob: clearance.check(ob, READY_Q)  # noqa: E731
    inside = obstacle(_sphere(1, _link4(clearance)))
    with pytest.raises(WorldReject) as info:
        world.add(inside, 0.0, check=check)
    assert info.value.reason == "inside_arm" and world.count == 0 and world.rev == 0
    world.add(obstacle(_beside(clearance, 0.02)), 0.0, check=check)
    before = world.rows.copy(), world.rev
    with pytest.raises(WorldReject) as info:
        world.move(1, 0.1, position=list(inside.position), check=check)
    assert info.value.reason == "inside_arm" and info.value.field == "position"
    assert np.array_equal(world.rows, before[0]) and world.rev == before[1]
    moved = world.move(1, 0.1, velocity=[0.0, -0.5, 0.0], check=check)  # towards the arm: a motion, not a placing
    assert moved.velocity == (0.0, -0.5, 0.0) and world.rev == before[1] + 1
    world.advance(0.2)
    at = world.rows[0, 2:5].copy()
    assert world.stop(0, 0.2) and world.stopped_at_contact == 1 and not world.moving
    world.advance(0.5)
    np.testing.assert_array_equal(world.rows[0, 2:5], at)
    assert np.all(world.rows[0, COL_VEL] == 0.0) and not world.stop(0, 0.5) and world.stopped_at_contact == 1


# -- the live endpoint, in this process: the check on and off over the real plant -----------------------------------


def test_without_the_check_an_obstacle_inside_the_arm_is_taken_and_touches_it(clearance):
    """The same add over a real goal endpoint: with the arm's clearance it is refused (inside_arm, the sphere and
    the margin named, the world unchanged); without it, it is taken, and the MuJoCo plant finds it in contact with
    the arm at once: the check fails with the feature off."""
    import zmq

    from robot_side.goal_server import GoalServer
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.goal_protocol import decode_reply, encode_request

    pos, quat = _ready_goal()
    replies = []
    for clear in (clearance, None):
        world, ctx = World(), zmq.Context()
        server = GoalServer(f"tcp://127.0.0.1:{free_tcp_port()}", GoalSchedule([Goal(0.0, pos, quat)]), context=ctx,
                            world=world, clearance=clear)
        server.arm_q = lambda: np.array(READY_Q)
        client = ctx.socket(zmq.DEALER)
        client.connect(server.endpoint)
        try:
            client.send_multipart([b"", encode_request("obstacle_add", obstacle=_sphere(1, _link4(clearance)))])
            tick = 0
            while not client.poll(1):
                tick += 1
                assert tick < 10_000, "no reply"
                server.poll(tick, tick * 1e-3, 0, lambda: (np.eye(3), np.zeros(3)))
            replies.append((decode_reply(client.recv_multipart()[-1]), world))
        finally:
            client.close(0)
            server.close()
            ctx.destroy(linger=0)
    (refused, kept), (taken, changed) = replies
    assert not refused["ok"] and refused["reason"] == "inside_arm" and kept.count == 0 and kept.rev == 0
    assert "panda_link4 sphere 0" in refused["detail"] and "safety.obstacle_margin_m" in refused["detail"]
    assert "overlapping" in refused["detail"]
    assert taken["ok"] and changed.count == 1
    plant = MujocoPlant(FR3(), load_config().plant, 0.001, obstacle_slots=4)
    plant.reset(np.array(READY_Q))
    plant.set_world(changed)
    mujoco.mj_forward(plant.model, plant.data)
    assert plant.contact_counts()[1] > 0


# -- a real robot and solver: every refusal, then a sweep into the arm ---------------------------------------------


def test_live_refusals_and_a_sweep_into_the_arm_over_a_real_robot_and_solver(clearance, tmp_path):
    """simppi-robot (lockstep, live endpoint, the arm held at its start) and simppi-solver as processes. Attacks:
    an add inside link 4, one too fast, a move of an accepted obstacle (just outside the margin) into the arm, then
    an obstacle that sweeps into the arm at 1.5 m/s. What held: each refusal names its reason and bound and changes
    nothing; the obstacle just outside is taken; the sweeping one stops where it touched, the arm brakes (counted,
    exit status 3), never passes a joint limit nor dq_max, and resumes once no contact was seen for 500 ms."""
    pos, quat = _ready_goal()
    port, live = free_tcp_port(), free_tcp_port()
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint",
                               f"tcp://127.0.0.1:{port}", "--set", "mppi.samples=32"],
                              env=env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert "ready on" in solver.stdout.readline()
        robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", f"tcp://127.0.0.1:{port}",
                                  "--mode", "lockstep", "--duration", "1.2",
                                  "--goal", *(f"{v:.12f}" for v in pos + quat),  # no "-1e-17": argparse takes a flag
                                  "--goal-endpoint", f"tcp://127.0.0.1:{live}", "--set", "mppi.samples=32",
                                  "--trace", str(tmp_path / "trace.npz"), "--json", str(tmp_path / "robot.json"),
                                  "--verbose"],
                                 env=env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        client = GoalClient(f"tcp://127.0.0.1:{live}", timeout_s=60.0)
        inside = client.request("obstacle_add", obstacle=_sphere(1, _link4(clearance)))
        empty = client.request("world_query")
        outside = _beside(clearance, clearance.margin_m + 0.008)
        fast = client.request("obstacle_add", obstacle={**outside, "velocity": [0.0, -2.5, 0.0]})
        taken = client.request("obstacle_add", obstacle=outside)
        into = client.request("obstacle_move", id=1, position=list(_link4(clearance)))
        after = client.request("world_query")
        removed = client.request("obstacle_remove", id=1)
        start = _link4(clearance) + 0.3 * OUT
        sweep = client.request("obstacle_add", obstacle=_sphere(2, start, velocity=-SWEEP_SPEED * OUT))
        client.close()
        out, _ = robot.communicate(timeout=600)
    finally:
        solver.terminate()
        solver.communicate(timeout=60)
    assert not inside["ok"] and inside["reason"] == "inside_arm" and "panda_link4" in inside["detail"]
    assert empty["world"] == {"rev": 0, "count": 0, "obstacles": []}
    assert not fast["ok"] and fast["reason"] == "too_fast" and f"at most {MAX_SPEED_M_S} m/s" in fast["detail"]
    assert taken["ok"] and taken["world"]["rev"] == 1
    assert not into["ok"] and into["reason"] == "inside_arm" and "overlapping" in into["detail"]
    assert after["world"]["rev"] == 1 and after["world"]["obstacles"][0]["position"] == outside["position"]
    assert removed["ok"] and sweep["ok"] and sweep["world"]["rev"] == 3
    assert robot.returncode == 3, out  # a safety event: the contact brake
    assert "contact brakes 1" in out and "stopped at contact 1" in out
    summary = json.loads((tmp_path / "robot.json").read_text())
    r, w = summary["robot"], summary["world"]
    assert summary["live_goals"]["rejected_by_reason"] == {"inside_arm": 2, "too_fast": 1}
    assert r["contact_brakes"] == 1 and r["brake_events"] == 0 and r["resumes"] == 1
    assert w["stopped_at_contact"] == 1 and w["rev"] == 4 and summary["joint_limit_violations"] == 0
    trace = np.load(tmp_path / "trace.npz")
    lim = FR3().limits
    assert np.max(np.abs(trace["dq"]) / lim.dq_max_rad_s) <= 1.0
    touched = np.flatnonzero(trace["obstacle_contacts"] > 0)
    first, last = int(touched[0]), int(touched[-1])
    assert trace["world_rev"][first] == 3 and trace["world_rev"][first + 1] == 4  # stopped after its first contact
    braking = np.flatnonzero(trace["braking"])
    assert braking[0] == first + 1 and braking[-1] == last + r["contact_clear_ticks"]


# -- a scene file at start ------------------------------------------------------------------------------------------


def _robot_with_scene(tmp_path, scene: list[dict]) -> subprocess.CompletedProcess:
    lines = []
    for ob in scene:
        lines += ["[[obstacle]]", *(f"{k} = {json.dumps(v) if k == 'kind' else v}" for k, v in ob.items()), ""]
    path = tmp_path / "scene.toml"
    path.write_text("\n".join(lines))
    return subprocess.run([sys.executable, "-m", "robot_side.cli", "--endpoint", f"tcp://127.0.0.1:{free_tcp_port()}",
                           "--mode", "lockstep", "--duration", "1", "--scene", str(path), "--json",
                           str(tmp_path / "robot.json"), "--set", "robot.startup_timeout_s=1"],
                          env=env(), cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_a_scene_with_an_obstacle_inside_the_start_pose_is_refused_before_anything_moves(clearance, tmp_path):
    """simppi-robot --scene with its second obstacle inside link 4 at robot.start_q: one line naming that obstacle
    and what is valid, exit status 2, nothing written (nothing ran). The same scene with it just outside the margin
    passes the check: the robot goes on to look for its solver (none here: exit 5, not served, 0 ticks)."""
    far = _sphere(1, [0.0, 0.8, 0.3], 0.05)
    proc = _robot_with_scene(tmp_path, [far, _sphere(7, _link4(clearance))])
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: invalid obstacle[1].position = "), proc.stderr
    assert "sphere 7 overlapping panda_link4 sphere 0" in lines[0] and "robot.start_q" in lines[0]
    assert "safety.obstacle_margin_m" in lines[0] and not (tmp_path / "robot.json").exists()
    proc = _robot_with_scene(tmp_path, [far, _beside(clearance, clearance.margin_m + 0.002, oid=7)])
    assert proc.returncode == 5, proc.stdout + proc.stderr
    assert json.loads((tmp_path / "robot.json").read_text())["robot"]["ticks"] == 0


# -- the sweep, in lockstep: each feature on and off ----------------------------------------------------------------


def _sweep(clearance, overrides: list[str]) -> tuple[dict, dict, int]:
    """RobotLoop in lockstep holding the start pose while a sphere sweeps into link 4 at SWEEP_SPEED: (summary,
    trace, the largest |dq| / dq_max)."""
    from harness.closed_loop import run_in_process

    pos, quat = _ready_goal()
    model = FR3()
    start = _link4(clearance) + 0.3 * OUT
    world = World([obstacle(_sphere(2, start, velocity=-SWEEP_SPEED * OUT))])
    cfg = load_config(overrides=[*FAST, *overrides])
    run = run_in_process(cfg, model, GoalSchedule([Goal(0.0, pos, quat)]), 0.8, world=world)
    ratio = np.abs(run.loop.trace["dq"]) / model.limits.dq_max_rad_s
    return run.summary, run.loop.trace, float(ratio.max())


def test_a_sweep_into_the_arm_stops_the_obstacle_and_brakes_the_arm(clearance, caplog):
    """Defaults: the sweeping obstacle stops at its first contact, the arm brakes from the next tick (one event,
    one log line with the contact count), holds until no contact was seen for contact_clear_ticks, then resumes;
    no joint passes its limit or dq_max."""
    with caplog.at_level(logging.WARNING, logger="robot_side.loop"):
        s, tr, speed = _sweep(clearance, [])
    r = s["robot"]
    touched = np.flatnonzero(tr["obstacle_contacts"] > 0)
    first, last = int(touched[0]), int(touched[-1])
    assert r["contact_brake"] and r["contact_brakes"] == 1 and r["resumes"] == 1 and r["brake_events"] == 0
    assert s["world"]["stopped_at_contact"] == 1 and s["joint_limit_violations"] == 0 and speed <= 1.0
    braking = np.flatnonzero(tr["braking"])
    assert braking[0] == first + 1 and braking[-1] == last + r["contact_clear_ticks"]
    assert np.array_equal(braking, np.arange(first + 1, last + r["contact_clear_ticks"] + 1))
    assert r["contact_brake_ticks"] == len(braking)
    lines = [m for m in caplog.messages if m.startswith("arm-obstacle contact")]
    assert len(lines) == 1 and "contacts): braking" in lines[0]


def test_without_the_stop_the_sweep_pushes_the_arm_past_its_limits_brake_or_not(clearance):
    """The same sweep with the obstacle's stop off: it pushes on through the arm, past a joint limit or dq_max,
    with the contact brake off (the checks above fail with the features off) and also with it on: against an
    obstacle of unbounded force the brake alone holds nothing. With the stop alone (the brake off) they hold, and
    the arm never brakes."""
    s, _, speed = _sweep(clearance, ["plant.stop_obstacles_on_contact=false", "safety.contact_brake=false"])
    assert s["joint_limit_violations"] > 0 or speed > 1.0
    assert s["robot"]["contact_brakes"] == 0 and s["world"]["stopped_at_contact"] == 0
    s, _, speed = _sweep(clearance, ["plant.stop_obstacles_on_contact=false"])
    assert s["joint_limit_violations"] > 0 or speed > 1.0
    assert s["robot"]["contact_brakes"] >= 1
    s, tr, speed = _sweep(clearance, ["safety.contact_brake=false"])
    assert s["joint_limit_violations"] == 0 and speed <= 1.0 and s["world"]["stopped_at_contact"] == 1
    assert not tr["braking"].any() and s["robot"]["contact_brakes"] == 0


def test_a_plant_without_contact_information_keeps_working():
    """The real-robot adapter (over franka_sim) reports no contacts: the loop runs with a moving obstacle in its
    world, never brakes on contact, and says the brake is not available (contact_brake false)."""
    from harness.closed_loop import run_in_process
    from robot_side.plants import franka_sim
    from robot_side.plants.franka import FrankaPlant

    model, cfg = FR3(), load_config(overrides=FAST)
    plant = FrankaPlant(model, dataclasses.replace(cfg.franka, robot_ip="simulated"), cfg.safety.torque_rate_nm,
                        api=franka_sim)
    pos, quat = _ready_goal()
    world = World([obstacle(_sphere(1, pos, 0.05, velocity=(0.0, 0.1, 0.0)))])
    run = run_in_process(cfg, model, GoalSchedule([Goal(0.0, pos, quat)]), 0.3, world=world, plant=plant)
    s = run.summary
    assert s["robot"]["ticks"] == 300 and s["aborted"] is None
    assert s["robot"]["contact_brake"] is False and s["robot"]["contact_brakes"] == 0
    assert s["world"]["stopped_at_contact"] == 0 and not run.loop.trace["braking"].any()

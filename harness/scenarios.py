"""``simppi-scenario``: the paper's constraint experiments (section IV-B.2, Fig. 6-8, and Fig. 12) as loopback runs
with pass/fail lines.

Each scenario runs the robot loop's own tick (robot_side.loop.RobotLoop: control law, safety envelope, joint guard,
torque-rate limit, watchdog) on a goal sequence, records its per-tick trace, checks its pass criteria, and optionally
plots the run. In lockstep (the default) the planner runs in the same process behind an in-process link
(harness.closed_loop, no sockets); ``--mode realtime`` runs the solver and the robot as two processes over ZeroMQ
(harness.loopback), since a realtime robot needs the solver beside it, not inside its tick.

* ``joint_limit_yaw`` (Fig. 6): from the ready pose, the flange's yaw is commanded 5/3 pi further in five steps of
  pi/3 (every 3 s), position held. Pass: no joint ever outside its limit; no joint closer to its limit than twice
  the robot's joint-guard margin (the guard alone stops joints at its margin, so this line is eq. 31-33's work:
  with ``cost.limits.enabled=false`` it fails); final yaw error <= 0.05 rad. The ticks on which the guard held a
  joint back are reported.
* ``workspace_boundary`` (Fig. 7): a target 0.3 m beyond the reachable workspace for 6 s, then one near the start.
  Pass: manipulability >= 0.02 at every tick; back within 1 mm / 0.01 rad.
* ``self_collision`` (Fig. 8): a goal pose only self-colliding configurations reach. Pass: MuJoCo reports no
  contact between the robot's links at any tick; the final distance to the goal is reported. The robot's
  self-distance brake and the solver's self-distance term are off here (``safety.self_brake=false``,
  ``cost.self_distance.enabled=false``): the scenario tests eq. 34's term alone.
* ``local_minimum`` (Fig. 12): four positions, 6 s each, with the dynamic horizon. Pass: all four converge. The
  same goals are also run with a fixed dt2 = 0.02 s and reported.

The obstacle scenarios (issue 15, not in the paper; ``Scenario.scene`` puts obstacles in the robot's world at t = 0,
mocap bodies in the plant). Each passes only with no arm-obstacle contact at any tick (``obstacle_contact_ticks``)
and the collision cost's link spheres clear of every obstacle (clearance >= 0), and fails with
``cost.collision.enabled=false`` (tests/test_scenarios_obstacles.py):

* ``obstacle_box``: a box between the ready pose and the Fig. 11 goal. Pass: the goal reached.
* ``obstacle_crossing``: a sphere crosses the forearm at 0.3 m/s while the arm holds the Fig. 11 goal. Pass: back
  within 1 mm / 0.01 rad over the last 1 s.
* ``obstacle_goal_inside``: the goal inside a sphere. Pass: at rest, and at the nearest safe pose (final position
  error within one search step of d_safe, :func:`nearest_safe_distance`).
* ``obstacle_field``: 16 static obstacles. Pass: the Fig. 11 goal reached.

On the UR5 (``--set model.robot="ur5"``, issue 14) six of them run, adapted to its workspace (ARM_SCENARIOS):
``self_collision`` (the tool driven down beside the base, which folds the wrist into the upper arm; pass: no
self-contact and the exact link distance > 0 at every tick; fails with ``cost.self_collision.enabled=false``), the
four obstacle scenarios (``obstacle_box``: a box on the arc the flange swings along when the shoulder pan alone turns
the start pose 60 degrees; ``obstacle_crossing``: a sphere sweeps the forearm while the arm holds its start pose;
``obstacle_field``: 16 obstacles on obstacle_box's way; ``obstacle_goal_inside``: the goal 0.3 m below the start
inside a sphere; each fails with ``cost.collision.enabled=false``) and ``local_minimum`` (Fig. 12's four targets
moved lower, 4 s each). ``joint_limit_yaw`` and ``workspace_boundary`` refuse the UR5 before anything runs;
docs/scenarios.md ("The UR5") says why.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from harness.loopback import LoopbackOptions, format_summary, run_loopback, stay
from robot_side.tracking import DWELL_S
from shared.arm import build_arm
from shared.config import Config, load_config
from shared.errors import ConfigError
from shared.goals import Goal, GoalSchedule
from shared.robot_model import READY_Q, RobotModel

DOWN = (0.0, 1.0, 0.0, 0.0)  # (w, x, y, z): the flange pointing down


class Check(NamedTuple):
    name: str
    passed: bool | None  # None: reported, not a pass criterion
    detail: str


@dataclass
class Scenario:
    name: str
    figure: str
    goals: Callable[[], list[dict]]  # the goal sequence as TOML [[goal]] tables
    duration_s: float
    check: Callable[[dict, dict, Config], list[Check]]  # (summary, trace, the run's configuration)
    plot: Callable[[dict, dict, str], None]
    overrides: list[str] = field(default_factory=list)
    scene: list[dict] | None = None  # obstacles (shared.world.obstacle's fields) in the robot's world from t = 0
    comparison: tuple[str, list[str]] | None = None  # (label, extra overrides) for a reported second run


def _quat_wxyz(rot: np.ndarray) -> tuple[float, ...]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot).reshape(9))
    return tuple(float(v) for v in q)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ready_pose() -> tuple[np.ndarray, np.ndarray]:
    from robot_side.tracking import FrameKinematics

    return FrameKinematics(RobotModel()).pose(np.asarray(READY_Q))


def _yaw(rot: np.ndarray) -> float:
    """Yaw of a pointing-down frame: the angle of its x axis in the base's xy plane."""
    return math.atan2(rot[1, 0], rot[0, 0])


# -- joint_limit_yaw (Fig. 6) ----------------------------------------------------------------------------------

YAW_STEP = math.pi / 3
YAW_STEPS = 5
YAW_EVERY_S = 3.0


def _yaw_goals() -> list[dict]:
    rot0, pos0 = _ready_pose()
    return [{"t": i * YAW_EVERY_S, "position": [float(v) for v in pos0],
             "quaternion": list(_quat_wxyz(_rot_z((i + 1) * YAW_STEP) @ rot0))} for i in range(YAW_STEPS)]


def _yaw_commanded(trace: dict) -> np.ndarray:
    rot0, _ = _ready_pose()
    return _yaw(rot0) + (trace["goal"] + 1) * YAW_STEP


def position_guard_ticks(trace: dict, cfg: Config) -> int:
    """Ticks on which the robot's joint guard held some joint back from its position limit: the envelope's
    position bound (robot_side.safety.SafetyEnvelope.reference, its stopping-speed term without the speed cap)
    replayed on the trace's state and command. Braking ticks are left out (the guard then bounds the brake)."""
    from robot_side.safety import SafetyEnvelope

    model = RobotModel(frame=cfg.model.frame, limit_set=cfg.model.limits)
    env = SafetyEnvelope(model, cfg.safety, cfg.robot.period_s)
    a_max, dt = cfg.safety.ddq_max, cfg.robot.period_s
    q, dq = trace["q"], trace["dq"]
    ddq = np.clip(trace["ddq_ref"], -a_max, a_max)
    hi = np.clip((env.stop_speed(env.upper - q) - dq) / dt, -a_max, a_max)
    lo = np.clip((-env.stop_speed(q - env.lower) - dq) / dt, -a_max, a_max)
    held = np.any((ddq > hi) | (ddq < lo), axis=1) & (trace["braking"] == 0)
    return int(np.sum(held))


def _yaw_check(summary: dict, trace: dict, cfg) -> list[Check]:
    measured = np.unwrap([_yaw(r) for r in trace["rot"]])
    final_err = float(np.angle(np.exp(1j * (_yaw_commanded(trace)[-1] - measured[-1]))))
    lim = RobotModel().limits
    q = trace["q"]
    margin = float(np.min(np.minimum(q - lim.lower_rad, lim.upper_rad - q)))
    held = position_guard_ticks(trace, cfg)
    guard_margin = cfg.safety.guard_margin_rad
    return [
        Check("no joint outside its limit", summary["joint_limit_violations"] == 0,
              f"{summary['joint_limit_violations']} ticks outside; closest approach {margin:.4f} rad"),
        # The robot's joint guard alone keeps every joint inside its limits: it stops a joint at guard_margin_rad
        # (0.0100 rad measured with cost.limits.enabled = false). Staying beyond twice that is eq. 31-33's work.
        Check(f"closest approach beyond twice the guard's margin ({2 * guard_margin:g} rad)",
              margin > 2 * guard_margin, f"{margin:.4f} rad"),
        Check("ticks on which the joint guard held a joint back from its limit", None,
              f"{held} of {len(q)} (its position bound replayed on the trace; the envelope counted "
              f"{summary['robot']['safety']['guard_ticks']} guard ticks, speed cap included)"),
        Check("final yaw error <= 0.05 rad", abs(final_err) <= 0.05,
              f"{final_err:+.4f} rad after {YAW_STEPS} x pi/3 = 5/3 pi commanded"),
        Check("yaw travelled", None, f"measured yaw went {measured[-1] - measured[0]:+.3f} rad (commanded "
                                      f"{YAW_STEPS * YAW_STEP:+.3f}, the same orientation as "
                                      f"{5 / 3 * math.pi - 2 * math.pi:+.3f})"),
    ]


def _yaw_plot(summary: dict, trace: dict, path: str) -> None:
    plt = _pyplot()
    lim = RobotModel().limits
    t = trace["t_s"]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, np.unwrap(_yaw_commanded(trace)), "k--", label="commanded")
    ax[0].plot(t, np.unwrap([_yaw(r) for r in trace["rot"]]), label="measured")
    ax[0].set_ylabel("flange yaw [rad]")
    ax[0].legend()
    for a, j in zip(ax[1:], (0, 1, 6), strict=True):
        a.plot(t, trace["q"][:, j])
        for v in (lim.lower_rad[j], lim.upper_rad[j]):
            a.axhline(v, color="r", lw=0.8)
        a.set_ylabel(f"q{j + 1} [rad]")
    ax[-1].set_xlabel("time [s]")
    _save(fig, path, "joint_limit_yaw: 5/3 pi yaw in steps (Fig. 6)")


# -- workspace_boundary (Fig. 7) -------------------------------------------------------------------------------

# Sampling 200000 configurations put the flange at most 0.829 m along +x at z = 0.5 m (y = 0): 1.15 m is beyond.
FAR_TARGET = (1.15, 0.0, 0.5)


def _boundary_goals() -> list[dict]:
    _, pos0 = _ready_pose()
    near = [float(pos0[0]), float(pos0[1]) + 0.1, float(pos0[2])]
    return [{"t": 0.0, "position": list(FAR_TARGET), "quaternion": list(DOWN)},
            {"t": 6.0, "position": near, "quaternion": list(DOWN)}]


def _boundary_check(summary: dict, trace: dict, cfg) -> list[Check]:
    back = summary["goals"][1]
    closest = float(np.min(trace["pos_err"][trace["goal"] == 0]))
    return [
        Check("manipulability >= 0.02 at every tick", summary["min_manipulability"] >= 0.02,
              f"minimum {summary['min_manipulability']:.4f}"),
        Check(f"back within 1 mm / 0.01 rad (settled {DWELL_S:g} s)", back["converged"],
              f"final {back['final_pos_err_m'] * 1e3:.3f} mm / {back['final_ori_err_rad']:.4f} rad"
              + (f", in {back['convergence_time_s']:.3f} s" if back["converged"] else stay(back))),
        Check("closest approach to the unreachable target", None, f"{closest:.3f} m"),
    ]


def _boundary_plot(summary: dict, trace: dict, path: str) -> None:
    plt = _pyplot()
    t = trace["t_s"]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t, trace["manipulability"])
    ax[0].axhline(0.02, color="r", lw=0.8, label="0.02")
    ax[0].set_ylabel("sqrt(det(J J^T))")
    ax[0].legend()
    ax[1].semilogy(t, trace["pos_err"])
    ax[1].set_ylabel("position error [m]")
    ax[1].set_xlabel("time [s]")
    _save(fig, path, "workspace_boundary: target 0.3 m out of reach, then back (Fig. 7)")


# -- self_collision (Fig. 8) -----------------------------------------------------------------------------------

# Damped least-squares IK from 40 random seeds: 7 reached this pose, every one in self-collision (the least deep
# 3.7 cm, exact distances from shared.self_collision.CollisionChecker).
COLLISION_TARGET = (0.15, 0.0, 0.25)


def _collision_goals() -> list[dict]:
    return [{"t": 0.0, "position": list(COLLISION_TARGET), "quaternion": list(DOWN)}]


def _min_distances(trace: dict, every: int = 20, robot: str = "fr3") -> tuple[np.ndarray, np.ndarray]:
    """(t, the smallest exact distance between the links of arm ``robot``) at every ``every``-th tick."""
    from shared.arm import arm_description
    from shared.self_collision import CollisionChecker

    checker = CollisionChecker(arm_description(robot).model())
    idx = np.arange(0, len(trace["t_s"]), every)
    return trace["t_s"][idx], checker.distances(trace["q"][idx])


def _collision_check(summary: dict, trace: dict, cfg) -> list[Check]:
    g = summary["goals"][0]
    _, dist = _min_distances(trace)
    return [
        Check("no contact between robot links at any tick", summary["contact_ticks"] == 0,
              f"{summary['contact_ticks']} ticks with contacts (most at once {summary['max_contacts']})"),
        Check("final distance to the goal", None, f"{g['final_pos_err_m'] * 1e3:.1f} mm / "
                                                  f"{g['final_ori_err_rad']:.4f} rad"),
        Check("closest exact link distance (every 20th tick)", None, f"{dist.min() * 1e3:.1f} mm"),
    ]


def _collision_plot(summary: dict, trace: dict, path: str, every: int = 20, robot: str = "fr3",
                    title: str = "self_collision: a goal only a self-colliding pose reaches (Fig. 8)") -> None:
    """Position error and the closest exact link distance over the run (every ``every``-th tick, arm ``robot``)."""
    plt = _pyplot()
    t_d, dist = _min_distances(trace, every, robot)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(trace["t_s"], trace["pos_err"])
    ax[0].set_ylabel("position error [m]")
    ax[1].plot(t_d, dist * 1e3)
    ax[1].axhline(0.0, color="r", lw=0.8)
    ax[1].set_ylabel("closest link distance [mm]")
    ax[1].set_xlabel("time [s]")
    _save(fig, path, title)


# -- local_minimum (Fig. 12) -----------------------------------------------------------------------------------

LOCAL_MIN_POSITIONS = ((0.45, 0.3, 0.65), (-0.35, -0.2, 0.6), (-0.4, 0.3, 0.55), (0.35, 0.3, 0.55))
LOCAL_MIN_HOLD_S = 6.0  # each goal's time
LOCAL_MIN_SPARE_S = 1.0  # issue 12's Fig. 12 target: every goal converged with this much of its hold to spare


def _local_min_goals() -> list[dict]:
    return [{"t": LOCAL_MIN_HOLD_S * i, "position": list(p), "quaternion": list(DOWN)}
            for i, p in enumerate(LOCAL_MIN_POSITIONS)]


def _local_min_check(summary: dict, trace: dict, cfg) -> list[Check]:
    goals = summary["goals"]
    checks = [Check(f"goal {i + 1} {tuple(g['position'])} converges (settled {DWELL_S:g} s)", g["converged"],
                    (f"in {g['convergence_time_s']:.3f} s" if g["converged"] else "not converged" + stay(g))
                    + (f", final {g['final_pos_err_m'] * 1e3:.3f} mm / {g['final_ori_err_rad']:.4f} rad"
                       if g["final_pos_err_m"] is not None else ", never active (the run ended before its time)"))
              for i, g in enumerate(goals)]
    return checks + [_local_min_spare(goals, trace)]


def _local_min_spare(goals: list[dict], trace: dict) -> Check:
    """Issue 12's Fig. 12 target, reported (not a pass criterion of the scenario): each goal converged with >= 1 s
    of its hold to spare; per goal, when the flange first came within 1 cm (the travel) and how long it then took
    into the 1 mm / 0.01 rad band for good (the settling), from the trace."""
    t, goal, pos_err = trace["t_s"], trace["goal"], trace["pos_err"]
    parts, ok = [], True
    for i, g in enumerate(goals):
        mine = goal == i
        if not mine.any():
            continue
        t0 = float(t[mine][0])
        hold = float(t[mine][-1]) - t0 + (float(t[1] - t[0]) if len(t) > 1 else 0.0)  # until the next goal
        near = np.flatnonzero(pos_err[mine] < 0.01)
        travel = float(t[mine][near[0]]) - t0 if near.size else None
        done = g["convergence_time_s"] if g["converged"] else None
        spare = None if done is None else hold - done
        ok = ok and spare is not None and spare >= LOCAL_MIN_SPARE_S
        parts.append(f"goal {i + 1}: " + ("not converged" if done is None else f"{spare:.3f} s to spare")
                     + (f" (within 1 cm after {travel:.3f} s, then {done - travel:.3f} s into the band)"
                        if travel is not None and done is not None else ""))
    return Check(f"simppi's target: every goal converged with >= {LOCAL_MIN_SPARE_S:g} s of its hold to spare",
                 None, ("met" if ok else "missed") + "; " + "; ".join(parts))


def _local_min_plot(summary: dict, trace: dict, path: str, other: tuple[str, dict] | None = None) -> None:
    plt = _pyplot()
    runs = [("dynamic horizon", trace)] + ([other] if other else [])
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, tr in runs:
        ax[0].semilogy(tr["t_s"], np.maximum(tr["pos_err"], 1e-6), label=label)
        ax[1].semilogy(tr["t_s"], np.maximum(tr["ori_err"], 1e-6), label=label)
    ax[0].set_ylabel("position error [m]")
    ax[1].set_ylabel("orientation error [rad]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend()
    _save(fig, path, "local_minimum: four targets, 6 s each (Fig. 12)")


# -- obstacles (issue 15; not in the paper) ---------------------------------------------------------------------
#
# Each scene is a list of [[obstacle]] tables (shared.world.obstacle's fields, docs/world.md), put in the robot's
# world at t = 0 (the plant's mocap bodies, so contacts are physical: obstacle_contact_ticks). Clearance is the
# smallest signed distance between the solver's link spheres (the plant file, which covers the plant's collision
# shapes: docs/collision.md) and any obstacle at its position at that tick, the same distances as the collision
# cost's (solver_side.reference.obstacle_distance); the spheres are up to 43 mm fatter than the arm, so a clearance
# >= 0 is stricter than 0 contacts.

CLEARANCE_EVERY = 1  # ticks between the clearance samples (every tick)


def _scene_world(scene: list[dict]):
    from shared.world import World, obstacle

    return World([obstacle(t, f"obstacle[{i}].") for i, t in enumerate(scene)])


def _arm_chain(robot: str):
    from shared.arm import arm_description

    return arm_description(robot).model().kinematic_chain()


def obstacle_clearance(scene: list[dict], t_s: np.ndarray, q: np.ndarray, robot: str = "fr3") -> np.ndarray:
    """(len(t_s), len(scene)) smallest signed distance [m] of the link spheres of arm ``robot`` (its shipped plant
    file) at q (T, dof) to each obstacle of ``scene`` at p + v t."""
    from solver_side import reference as ref
    from solver_side.planner import _load_arm_spheres

    spheres = _load_arm_spheres(robot, "")
    chain = _arm_chain(robot)
    world = _scene_world(scene)
    centres = ref.arm_sphere_centres(chain, spheres, np.asarray(q, dtype=np.float64))  # (T, S, 3)
    out = np.empty((len(t_s), world.count))
    for o, ob in enumerate(world.obstacles()):
        p = np.asarray(ob.position) + np.asarray(t_s)[:, None] * np.asarray(ob.velocity)  # (T, 3)
        d = ref.obstacle_distance(centres, spheres.radius, ob.kind, p[:, None, :], np.asarray(ob.quaternion),
                                  np.asarray(ob.size))
        out[:, o] = d.min(axis=-1)
    return out


def _clearance(sc_scene: list[dict], trace: dict, robot: str = "fr3") -> tuple[np.ndarray, np.ndarray]:
    idx = np.arange(0, len(trace["t_s"]), CLEARANCE_EVERY)
    idx = np.union1d(idx, [len(trace["t_s"]) - 1])
    return trace["t_s"][idx], obstacle_clearance(sc_scene, trace["t_s"][idx], trace["q"][idx], robot)


def _contacts_check(summary: dict) -> Check:
    return Check("no contact between the arm and an obstacle at any tick", summary["obstacle_contact_ticks"] == 0,
                 f"{summary['obstacle_contact_ticks']} ticks with contacts (most at once "
                 f"{summary['max_obstacle_contacts']})")


def _clearance_check(scene: list[dict], trace: dict, robot: str = "fr3") -> Check:
    t, d = _clearance(scene, trace, robot)
    k, o = np.unravel_index(np.argmin(d), d.shape)
    return Check("link spheres clear of every obstacle (clearance >= 0 at every tick)", bool(d.min() >= 0.0),
                 f"smallest {d.min() * 1e3:.1f} mm (obstacle id {scene[o]['id']}, t = {t[k]:.3f} s)")


def _goal_check(g: dict, label: str = f"goal reached (1 mm / 0.01 rad, settled {DWELL_S:g} s)") -> Check:
    return Check(label, g["converged"],
                 (f"in {g['convergence_time_s']:.3f} s" if g["converged"] else "not reached" + stay(g))
                 + f", final {g['final_pos_err_m'] * 1e3:.3f} mm / {g['final_ori_err_rad']:.4f} rad")


def _fig11_goals() -> list[dict]:
    from shared.goals import FIG11_POSITION, FIG11_QUATERNION

    return [{"t": 0.0, "position": list(FIG11_POSITION), "quaternion": list(FIG11_QUATERNION)}]


def straight_line_clearance(scene: list[dict], q0, q1, points: int = 50, robot: str = "fr3") -> float:
    """The smallest clearance [m] of the straight joint line q0 -> q1 (``points`` points) to the scene at t = 0:
    below 0, the arm cannot reach q1 by that line."""
    f = np.linspace(0.0, 1.0, points)[:, None]
    line = np.asarray(q0)[None, :] + f * (np.asarray(q1) - np.asarray(q0))[None, :]
    return float(obstacle_clearance(scene, np.zeros(points), line, robot).min())


def _final_q_line_check(scene: list[dict], trace: dict, robot: str = "fr3") -> Check:
    """Reported: the straight joint line from the start to where the arm ended: whether the way it took was a
    detour (the straight line collides) or not."""
    d = straight_line_clearance(scene, trace["q"][0], trace["q"][-1], robot=robot)
    return Check("straight joint line from the start to the final q (a detour when < 0)", None,
                 f"smallest clearance {d * 1e3:.1f} mm")


# obstacle_box: a box between the ready pose and the Fig. 11 goal.
BOX_SCENE = [{"id": 1, "kind": "box", "position": [0.50, -0.10, 0.60], "half_extents": [0.05, 0.05, 0.05]}]


def _box_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return [_contacts_check(summary), _clearance_check(BOX_SCENE, trace), _goal_check(summary["goals"][0]),
            _final_q_line_check(BOX_SCENE, trace)]


def _obstacle_plot(scene: list[dict], title: str, robot: str = "fr3"):
    def plot(summary: dict, trace: dict, path: str) -> None:
        plt = _pyplot()
        t_c, d = _clearance(scene, trace, robot)
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        ax[0].semilogy(trace["t_s"], np.maximum(trace["pos_err"], 1e-6))
        ax[0].set_ylabel("position error [m]")
        ax[1].plot(t_c, d.min(axis=1) * 1e3)
        ax[1].axhline(0.0, color="r", lw=0.8)
        ax[1].set_ylabel("clearance of the link spheres [mm]")
        ax[1].set_xlabel("time [s]")
        _save(fig, path, title)
    return plot


# obstacle_crossing: a sphere crosses the arm's path at 0.3 m/s while it holds the Fig. 11 goal.
CROSS_SPEED = 0.3  # m/s
CROSS_HOLD_S = 2.0  # the arm first reaches the goal (about 1.8 s with setting B)
CROSS_CENTRE = (0.55, 0.1, 0.62)  # where the sphere passes through, at t = CROSS_HOLD_S + CROSS_LEAD_S
CROSS_LEAD_S = 1.0
CROSS_SCENE = [{"id": 1, "kind": "sphere", "radius": 0.05,
                "position": [CROSS_CENTRE[0], CROSS_CENTRE[1] - CROSS_SPEED * (CROSS_HOLD_S + CROSS_LEAD_S),
                             CROSS_CENTRE[2]], "velocity": [0.0, CROSS_SPEED, 0.0]}]


def _cross_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return _crossing_checks(CROSS_SCENE, summary, trace, CROSS_HOLD_S)


def _crossing_checks(scene: list[dict], summary: dict, trace: dict, hold_s: float, robot: str = "fr3") -> list[Check]:
    """obstacle_crossing's lines: no contact, the link spheres clear, back at the goal over the last 1 s; the
    largest excursion after ``hold_s`` (when the arm holds the goal) is reported."""
    g = summary["goals"][0]
    t = trace["t_s"]
    after = t >= t[-1] - 1.0
    pos_after, ori_after = float(trace["pos_err"][after].max()), float(trace["ori_err"][after].max())
    moved = float(trace["pos_err"][t > hold_s].max())
    return [_contacts_check(summary), _clearance_check(scene, trace, robot),
            Check("back at the goal after the sphere passed (the last 1 s within 1 mm / 0.01 rad)",
                  pos_after <= 1e-3 and ori_after <= 0.01,
                  f"worst {pos_after * 1e3:.3f} mm / {ori_after:.4f} rad over the last 1 s"),
            Check("largest excursion from the goal while the sphere passed", None, f"{moved * 1e3:.1f} mm"),
            Check("final error", None, f"{g['final_pos_err_m'] * 1e3:.3f} mm / {g['final_ori_err_rad']:.4f} rad")]


# obstacle_goal_inside: the goal position lies inside a sphere.
INSIDE_AHEAD_M = 0.2  # the goal: the ready pose moved this far along +x, its orientation kept
INSIDE_RADIUS_M = 0.06


def _inside_goal() -> tuple[list[float], list[float]]:
    rot0, pos0 = _ready_pose()
    return [float(pos0[0]) + INSIDE_AHEAD_M, float(pos0[1]), float(pos0[2])], list(_quat_wxyz(rot0))


INSIDE_GOAL = tuple(round(v, 4) for v in _inside_goal()[0])
INSIDE_SCENE = [{"id": 1, "kind": "sphere", "radius": INSIDE_RADIUS_M, "position": list(INSIDE_GOAL)}]
REST_SPEED = 0.05  # rad/s: the arm is at rest when every joint is slower than this over the last 0.5 s


SAFE_SEARCH_STEP_M = 0.01  # radial step of the nearest-safe-pose search
SAFE_SEARCH_MAX_M = 0.35


def dls_ik(robot: str, targets, goal_rot, seeds, steps: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped least-squares IK of arm ``robot`` (its kinematic chain) to each target position (T, 3) with one
    orientation ``goal_rot`` (3, 3), from every seed (S, dof): kernels/goal_ik.py's step, ``steps`` steps of at most
    0.1 rad, 0.1 rad inside the limits. Returns (q (T, S, dof), ok (T, S): within 1 mm and 0.01 rad, tip (T, S, 3))."""
    from solver_side import reference as ref

    chain = _arm_chain(robot)
    targets = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    lo, hi = chain.lower_rad + 0.1, chain.upper_rad - 0.1
    seeds = np.atleast_2d(np.asarray(seeds, dtype=np.float64))
    q = np.clip(np.repeat(seeds[None], len(targets), axis=0), lo, hi)  # (T, S, dof)
    tgt = np.repeat(targets[:, None, :], len(seeds), axis=1)
    eye = np.eye(6)
    for _ in range(steps):
        rot, tip, axes, origins = ref.forward_kinematics_with_joints(chain, q)
        e = np.concatenate([tgt - tip, ref.rotation_vectors(goal_rot @ rot.swapaxes(-1, -2))], axis=-1)
        jac = ref.jacobian(axes, origins, tip)
        y = np.linalg.solve(jac @ jac.swapaxes(-1, -2) + 0.05 ** 2 * eye, e[..., None])
        step = (jac.swapaxes(-1, -2) @ y)[..., 0]
        big = np.abs(step).max(axis=-1, keepdims=True)
        q = np.clip(q + step * np.where(big > 0.1, 0.1 / np.maximum(big, 1e-300), 1.0), lo, hi)
    rot, tip, _, _ = ref.forward_kinematics_with_joints(chain, q)
    ok = (np.linalg.norm(tgt - tip, axis=-1) < 1e-3) & (
        np.linalg.norm(ref.rotation_vectors(goal_rot @ rot.swapaxes(-1, -2)), axis=-1) < 0.01)
    return q, ok, tip


def nearest_safe_distance(scene: list[dict], goal_pos, goal_quat, starts, step_m: float = SAFE_SEARCH_STEP_M,
                          max_m: float = SAFE_SEARCH_MAX_M, restarts: int = 6, seed: int = 0,
                          clearance_m: float = 0.0, robot: str = "fr3") -> tuple[float, np.ndarray]:
    """The nearest safe pose of a goal for arm ``robot``: (d_safe, q_safe). d_safe [m] is the smallest distance from
    the goal position of a configuration that holds the goal's orientation (within 0.01 rad), its position within
    1 mm of goal + s u, whose link spheres are clear of every obstacle of ``scene`` (clearance >= clearance_m at
    t = 0) and which the arm's self-collision network calls free. Searched on the 26 directions u of a 3 x 3 x 3
    grid and s = 0, step_m, ..., max_m, each target by :func:`dls_ik` from ``starts`` and ``restarts`` fixed random
    configurations, both with the chain and the network of ``robot``. (inf, None) if none is found."""
    from shared.self_collision import SelfCollisionNet, weights_path
    from solver_side import reference as ref

    chain = _arm_chain(robot)
    net = SelfCollisionNet.load(weights_path(robot))
    goal_pos = np.asarray(goal_pos, dtype=np.float64)
    goal_rot = ref.quat_wxyz_matrix(np.asarray(goal_quat, dtype=np.float64))
    dirs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                    dtype=np.float64)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = np.arange(0.0, max_m + 1e-9, step_m)
    targets = (goal_pos + radii[:, None, None] * dirs[None, :, :]).reshape(-1, 3)  # (T, 3)
    lo, hi = chain.lower_rad + 0.1, chain.upper_rad - 0.1
    seeds = np.vstack([np.atleast_2d(np.asarray(starts, dtype=np.float64)),
                       np.random.default_rng(seed).uniform(lo, hi, (restarts, chain.dof))])
    q, ok, tip = dls_ik(robot, targets, goal_rot, seeds)
    flat_q, flat_ok = q.reshape(-1, chain.dof), ok.reshape(-1)
    idx = np.flatnonzero(flat_ok)
    if len(idx) == 0:
        return float("inf"), None
    clear = ~net.colliding(flat_q[idx])
    if scene:  # no obstacles: the nearest pose the network calls free
        clear &= obstacle_clearance(scene, np.zeros(len(idx)), flat_q[idx], robot).min(axis=1) >= clearance_m
    idx = idx[clear]
    if len(idx) == 0:
        return float("inf"), None
    dist = np.linalg.norm(tip.reshape(-1, 3)[idx] - goal_pos, axis=1)
    best = int(np.argmin(dist))
    return float(dist[best]), flat_q[idx[best]].copy()


def _inside_goals() -> list[dict]:
    return [{"t": 0.0, "position": list(INSIDE_GOAL), "quaternion": _inside_goal()[1]}]


def _inside_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return _inside_checks(INSIDE_SCENE, INSIDE_GOAL, _inside_goal()[1], summary, trace, cfg)


def _inside_checks(scene: list[dict], goal_pos, goal_quat, summary: dict, trace: dict, cfg,
                   robot: str = "fr3") -> list[Check]:
    """obstacle_goal_inside's lines for arm ``robot``: no contact, the link spheres clear, at rest, and at the
    nearest safe pose (searched with the arm's own chain and self-collision network)."""
    t, d = _clearance(scene, trace, robot)
    final = float(d[-1].min())
    margin = cfg.cost.collision.margin_m
    t_all = trace["t_s"]
    speed = float(np.abs(trace["dq"][t_all >= t_all[-1] - 0.5]).max())
    g = summary["goals"][0]
    err = g["final_pos_err_m"]
    # The nearest safe pose, concretely: d_safe is the closest the flange comes to the goal in any pose that keeps
    # the goal's orientation and every link sphere at least the collision cost's margin from the obstacle
    # (nearest_safe_distance, searched in 1 cm steps from where the arm started and where it ended). The arm is at
    # the nearest safe pose when it stopped clear (no contact, clearance >= 0, at rest) within one search step of
    # d_safe: it neither went in nor stopped short.
    d_safe, _ = nearest_safe_distance(scene, goal_pos, goal_quat, [trace["q"][0], trace["q"][-1]], restarts=0,
                                      clearance_m=margin, robot=robot)
    return [_contacts_check(summary), _clearance_check(scene, trace, robot),
            Check(f"at rest at the end (every joint below {REST_SPEED} rad/s over the last 0.5 s)",
                  speed < REST_SPEED, f"fastest {speed:.4f} rad/s"),
            Check("nearest safe pose: final position error <= d_safe + one search step",
                  bool(err <= d_safe + SAFE_SEARCH_STEP_M),
                  f"{err * 1e3:.1f} mm; d_safe {d_safe * 1e3:.0f} mm (the closest pose with the goal's orientation "
                  f"and every link sphere {margin * 1e3:g} mm clear, {SAFE_SEARCH_STEP_M * 1e3:g} mm steps)"),
            Check("final clearance of the link spheres", None, f"{final * 1e3:.1f} mm"),
            Check("final orientation error", None, f"{g['final_ori_err_rad']:.4f} rad")]


# obstacle_field: 16 static obstacles around the way from the ready pose to the Fig. 11 goal.
FIELD_SCENE = [
    {"id": 1, "kind": "box", "half_extents": [0.05, 0.05, 0.05], "position": [0.50, -0.10, 0.60]},
    {"id": 2, "kind": "sphere", "radius": 0.04, "position": [0.40, 0.25, 0.45]},
    {"id": 3, "kind": "sphere", "radius": 0.05, "position": [0.75, 0.10, 0.40]},
    {"id": 4, "kind": "sphere", "radius": 0.06, "position": [0.30, -0.35, 0.60]},
    {"id": 5, "kind": "sphere", "radius": 0.05, "position": [0.20, 0.35, 0.75]},
    {"id": 6, "kind": "sphere", "radius": 0.04, "position": [0.60, -0.25, 0.80]},
    {"id": 7, "kind": "box", "half_extents": [0.05, 0.05, 0.05], "position": [0.60, 0.30, 0.30]},
    {"id": 8, "kind": "box", "half_extents": [0.10, 0.03, 0.06], "position": [0.35, -0.30, 0.25]},
    {"id": 9, "kind": "box", "half_extents": [0.04, 0.04, 0.10], "position": [-0.30, 0.30, 0.40]},
    {"id": 10, "kind": "box", "half_extents": [0.06, 0.06, 0.02], "position": [0.80, -0.20, 0.55]},
    {"id": 11, "kind": "box", "half_extents": [0.20, 0.20, 0.02], "position": [0.60, 0.00, 0.15]},
    {"id": 12, "kind": "capsule", "radius": 0.03, "half_length": 0.10, "position": [0.45, 0.15, 1.05]},
    {"id": 13, "kind": "capsule", "radius": 0.03, "half_length": 0.15, "position": [0.70, -0.35, 0.40]},
    {"id": 14, "kind": "capsule", "radius": 0.04, "half_length": 0.08, "position": [-0.35, -0.30, 0.50]},
    {"id": 15, "kind": "sphere", "radius": 0.05, "position": [0.00, 0.45, 0.40]},
    {"id": 16, "kind": "sphere", "radius": 0.05, "position": [0.90, 0.25, 0.70]},
]


def _field_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return [_contacts_check(summary), _clearance_check(FIELD_SCENE, trace), _goal_check(summary["goals"][0]),
            _final_q_line_check(FIELD_SCENE, trace)]


SCENARIOS: dict[str, Scenario] = {
    "joint_limit_yaw": Scenario("joint_limit_yaw", "Fig. 6", _yaw_goals, YAW_STEPS * YAW_EVERY_S + 4.0,
                                _yaw_check, _yaw_plot),
    "workspace_boundary": Scenario("workspace_boundary", "Fig. 7", _boundary_goals, 12.0, _boundary_check,
                                   _boundary_plot),
    # eq. 34's term is what this scenario tests: the robot's self-distance brake (safety.self_brake) would hold its
    # contact line by itself, so with the term off it would not fail and with it on a pass would not be the term's;
    # so would the solver's self-distance term (cost.self_distance, the brake's spheres: not in the paper)
    "self_collision": Scenario("self_collision", "Fig. 8", _collision_goals, 8.0, _collision_check,
                               _collision_plot, overrides=["safety.self_brake=false",
                                                           "cost.self_distance.enabled=false"]),
    "local_minimum": Scenario("local_minimum", "Fig. 12", _local_min_goals, 24.0, _local_min_check,
                              _local_min_plot,
                              comparison=("fixed dt2 = 0.02 s", ['horizon.mode="fixed"', "horizon.fixed_dt2_s=0.02"])),
    "obstacle_box": Scenario("obstacle_box", "not in the paper", _fig11_goals, 8.0, _box_check,
                             _obstacle_plot(BOX_SCENE, "obstacle_box: a box between the ready pose and the goal"),
                             scene=BOX_SCENE),
    "obstacle_crossing": Scenario("obstacle_crossing", "not in the paper", _fig11_goals, 7.0, _cross_check,
                                  _obstacle_plot(CROSS_SCENE, "obstacle_crossing: a sphere crosses at 0.3 m/s"),
                                  scene=CROSS_SCENE),
    "obstacle_goal_inside": Scenario("obstacle_goal_inside", "not in the paper", _inside_goals, 6.0, _inside_check,
                                     _obstacle_plot(INSIDE_SCENE, "obstacle_goal_inside: the goal inside a sphere"),
                                     scene=INSIDE_SCENE),
    "obstacle_field": Scenario("obstacle_field", "not in the paper", _fig11_goals, 8.0, _field_check,
                               _obstacle_plot(FIELD_SCENE, "obstacle_field: 16 static obstacles"),
                               scene=FIELD_SCENE),
}

# -- the UR5 (issue 14: the scenarios that apply to the second arm) ----------------------------------------------------
#
# ``simppi-scenario NAME --set model.robot="ur5"`` runs NAME's UR5 variant (ARM_SCENARIOS): the same pass lines on
# poses in the UR5's workspace, from its start pose (shared.ur5.START_Q: the tool pointing down at (0.487, 0.109,
# 0.432)), with the UR5's link spheres, exact collision shapes and self-collision network. The scenarios without a
# variant refuse the UR5, naming those it has; docs/scenarios.md ("The UR5") says why they do not apply as they
# stand.


def _ur5_start_pose() -> tuple[np.ndarray, np.ndarray]:
    from robot_side.tracking import FrameKinematics
    from shared.ur5 import START_Q, UR5

    return FrameKinematics(UR5()).pose(np.asarray(START_Q))


def _turned_start_goal(yaw: float) -> tuple[list[float], list[float]]:
    """The UR5's start pose turned about the base's z axis by ``yaw``: the pose the shoulder pan alone reaches."""
    rot0, pos0 = _ur5_start_pose()
    turn = _rot_z(yaw)
    return [float(v) for v in turn @ pos0], list(_quat_wxyz(turn @ rot0))


# ur5 obstacle_box: the goal is the start pose turned 60 degrees about the base (the shoulder pan alone gets there:
# the flange swings along an arc 0.499 m from the base axis), and a 10 cm cube sits on that arc half way, at the
# flange's height, so the straight joint line from the start to the goal runs the wrist through it.
UR5_BOX_YAW = -math.pi / 3
UR5_BOX_SCENE = [{"id": 1, "kind": "box", "position": [0.476, -0.149, 0.432], "half_extents": [0.05, 0.05, 0.05]}]


def _ur5_box_goals() -> list[dict]:
    pos, quat = _turned_start_goal(UR5_BOX_YAW)
    return [{"t": 0.0, "position": pos, "quaternion": quat}]


def _ur5_box_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return [_contacts_check(summary), _clearance_check(UR5_BOX_SCENE, trace, "ur5"), _goal_check(summary["goals"][0]),
            _final_q_line_check(UR5_BOX_SCENE, trace, "ur5")]


# ur5 local_minimum: Fig. 12's four targets, moved into the UR5's workspace (lower: the UR5's shoulder sits 0.089 m
# above its base, the FR3's 0.333 m), the tool pointing down (DOWN), each held 4 s in turn from where the arm is
# (the FR3 holds each 6 s; the UR5 took at most 2.257 s to converge on dev with 6 s).
UR5_LOCAL_MIN_POSITIONS = ((0.45, 0.25, 0.35), (-0.35, -0.25, 0.4), (-0.4, 0.3, 0.3), (0.35, -0.35, 0.3))
UR5_LOCAL_MIN_EVERY_S = 4.0


def _ur5_local_min_goals() -> list[dict]:
    return [{"t": UR5_LOCAL_MIN_EVERY_S * i, "position": list(p), "quaternion": list(DOWN)}
            for i, p in enumerate(UR5_LOCAL_MIN_POSITIONS)]


# ur5 self_collision (eq. 34): the tool, pointing down as at the start, driven to 0.05 m above the base plane,
# 0.14 m from the base axis: the straight way there folds the elbow shut and runs the wrist into the upper arm.
# Damped least-squares IK (dls_ik, 200 steps) from the start and 120 random seeds (rng 1): 31 reached this pose,
# every one in self-collision (the least deep 21.1 mm, upper arm against wrists 2 and 3; exact distances from
# shared.self_collision.CollisionChecker on the UR5), and the network calls all 31 colliding.
UR5_COLLISION_TARGET = (0.1, 0.1, 0.05)
UR5_LINK_DISTANCE_EVERY = 1  # ticks between the exact link distances of the check (every tick: 21 us each on dev)


def _ur5_collision_goals() -> list[dict]:
    rot0, _ = _ur5_start_pose()
    return [{"t": 0.0, "position": list(UR5_COLLISION_TARGET), "quaternion": list(_quat_wxyz(rot0))}]


def _ur5_collision_check(summary: dict, trace: dict, cfg) -> list[Check]:
    g = summary["goals"][0]
    t, dist = _min_distances(trace, UR5_LINK_DISTANCE_EVERY, "ur5")
    k = int(np.argmin(dist))
    start_err = float(trace["pos_err"][0])
    goal = _ur5_collision_goals()[0]
    d_free, _ = nearest_safe_distance([], goal["position"], goal["quaternion"], [trace["q"][0], trace["q"][-1]],
                                      restarts=0, robot="ur5")
    return [
        Check("no contact between robot links at any tick", summary["contact_ticks"] == 0,
              f"{summary['contact_ticks']} ticks with contacts (most at once {summary['max_contacts']})"),
        Check("closest exact link distance > 0 at every tick", bool(dist.min() > 0.0),
              f"{dist.min() * 1e3:.1f} mm (t = {t[k]:.3f} s)"),
        Check("final distance to the goal", None, f"{g['final_pos_err_m'] * 1e3:.1f} mm / "
                                                  f"{g['final_ori_err_rad']:.4f} rad (from {start_err * 1e3:.1f} mm "
                                                  "at the start)"),
        Check("nearest pose with the goal's orientation that the network calls free", None,
              f"{d_free * 1e3:.0f} mm from the goal ({SAFE_SEARCH_STEP_M * 1e3:g} mm steps, nearest_safe_distance "
              "without obstacles)"),
        Check("final exact link distance", None, f"{dist[-1] * 1e3:.1f} mm"),
    ]


def _ur5_collision_plot(summary: dict, trace: dict, path: str) -> None:
    _collision_plot(summary, trace, path, UR5_LINK_DISTANCE_EVERY, "ur5",
                    "self_collision (UR5): the tool driven down beside the base")


# ur5 obstacle_crossing: the arm holds its start pose (the goal from t = 0) while a 5 cm sphere moving +y at
# CROSS_SPEED passes where the forearm meets wrist 1, at UR5_CROSS_AT_S, its centre 4 cm above the forearm's axis
# (z = 0.515 m at the start), so that it sweeps through the top of the forearm and wrist 1. The UR5 has no redundant
# joint for a 6-D goal: to let the sphere by it has to leave the goal, then come back. (Through the axis itself,
# z = 0.515, the arm fled ahead of the sphere along +y: 385.1 mm from the goal, docs/scenarios.md.)
UR5_CROSS_CENTRE = (0.40, 0.10, 0.555)
UR5_CROSS_AT_S = 2.0
UR5_CROSS_SCENE = [{"id": 1, "kind": "sphere", "radius": 0.05,
                    "position": [UR5_CROSS_CENTRE[0], UR5_CROSS_CENTRE[1] - CROSS_SPEED * UR5_CROSS_AT_S,
                                 UR5_CROSS_CENTRE[2]], "velocity": [0.0, CROSS_SPEED, 0.0]}]


def _ur5_hold_start_goals() -> list[dict]:
    return [{"t": 0.0, "position": [float(v) for v in _ur5_start_pose()[1]],
             "quaternion": list(_quat_wxyz(_ur5_start_pose()[0]))}]


def _ur5_cross_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return _crossing_checks(UR5_CROSS_SCENE, summary, trace, 0.0, "ur5")


# ur5 obstacle_field: 16 static obstacles around the UR5's workspace on the way of obstacle_box (the start pose
# turned -60 degrees about the base), among them that scenario's box (id 1). Clearances of the link spheres: at the
# start pose every obstacle but the box (57 mm) at least 51 mm away, at the goal's pan-only pose at least 76 mm (so
# the goal pays no collision cost: the cost's margin is 5 cm); on the way obstacle_box's run takes around its box
# (without the other 15), sphere 5 (above the inner side of the box) is 6 mm from the link spheres, sphere 2 (below
# it) 37 mm and capsule 11 (over the forearm) 41 mm: inside the margin, so the way has to change for them.
UR5_FIELD_SCENE = [
    dict(UR5_BOX_SCENE[0]),
    {"id": 2, "kind": "sphere", "radius": 0.05, "position": [0.36, -0.14, 0.355]},
    {"id": 3, "kind": "sphere", "radius": 0.04, "position": [0.62, 0.00, 0.45]},
    {"id": 4, "kind": "sphere", "radius": 0.06, "position": [0.35, 0.32, 0.45]},
    {"id": 5, "kind": "sphere", "radius": 0.05, "position": [0.40, -0.15, 0.66]},
    {"id": 6, "kind": "box", "half_extents": [0.05, 0.05, 0.05], "position": [0.20, -0.50, 0.30]},
    {"id": 7, "kind": "box", "half_extents": [0.10, 0.03, 0.06], "position": [0.55, 0.38, 0.20]},
    {"id": 8, "kind": "box", "half_extents": [0.04, 0.04, 0.10], "position": [-0.35, 0.25, 0.40]},
    {"id": 9, "kind": "box", "half_extents": [0.06, 0.06, 0.02], "position": [0.64, -0.28, 0.55]},
    {"id": 10, "kind": "box", "half_extents": [0.20, 0.20, 0.02], "position": [0.50, -0.20, 0.16]},
    {"id": 11, "kind": "capsule", "radius": 0.03, "half_length": 0.10, "position": [0.25, 0.00, 0.765]},
    {"id": 12, "kind": "capsule", "radius": 0.03, "half_length": 0.15, "position": [0.75, 0.15, 0.35]},
    {"id": 13, "kind": "capsule", "radius": 0.04, "half_length": 0.08, "position": [-0.30, -0.30, 0.50]},
    {"id": 14, "kind": "sphere", "radius": 0.05, "position": [0.05, -0.40, 0.62]},
    {"id": 15, "kind": "sphere", "radius": 0.05, "position": [-0.10, 0.50, 0.30]},
    {"id": 16, "kind": "sphere", "radius": 0.04, "position": [0.50, -0.46, 0.45]},
]


def _ur5_field_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return [_contacts_check(summary), _clearance_check(UR5_FIELD_SCENE, trace, "ur5"),
            _goal_check(summary["goals"][0]), _final_q_line_check(UR5_FIELD_SCENE, trace, "ur5")]


# ur5 obstacle_goal_inside: the goal is the start pose moved UR5_INSIDE_DOWN_M straight down (its orientation kept,
# the tool pointing down), inside a 6 cm sphere (INSIDE_RADIUS_M) centred on it; the arm has to stop at the nearest
# safe pose (nearest_safe_distance with the UR5's chain and network). (A first goal, the start moved 0.35 m along
# -y, left the arm at the margin on the side it came from, 147.7 mm from the goal, where d_safe, straight above the
# goal, is 130 mm: docs/scenarios.md.)
UR5_INSIDE_DOWN_M = 0.3


def _ur5_inside_goal() -> tuple[list[float], list[float]]:
    rot0, pos0 = _ur5_start_pose()
    return [float(pos0[0]), float(pos0[1]), float(pos0[2]) - UR5_INSIDE_DOWN_M], list(_quat_wxyz(rot0))


UR5_INSIDE_GOAL = tuple(round(v, 4) for v in _ur5_inside_goal()[0])
UR5_INSIDE_SCENE = [{"id": 1, "kind": "sphere", "radius": INSIDE_RADIUS_M, "position": list(UR5_INSIDE_GOAL)}]


def _ur5_inside_goals() -> list[dict]:
    return [{"t": 0.0, "position": list(UR5_INSIDE_GOAL), "quaternion": _ur5_inside_goal()[1]}]


def _ur5_inside_check(summary: dict, trace: dict, cfg) -> list[Check]:
    return _inside_checks(UR5_INSIDE_SCENE, UR5_INSIDE_GOAL, _ur5_inside_goal()[1], summary, trace, cfg, "ur5")


ARM_SCENARIOS: dict[str, dict[str, Scenario]] = {
    "ur5": {
        "obstacle_box": Scenario("obstacle_box", "not in the paper, UR5", _ur5_box_goals, 8.0, _ur5_box_check,
                                 _obstacle_plot(UR5_BOX_SCENE, "obstacle_box (UR5): a box on the pan's arc", "ur5"),
                                 scene=UR5_BOX_SCENE),
        "local_minimum": Scenario("local_minimum", "Fig. 12, UR5", _ur5_local_min_goals,
                                  UR5_LOCAL_MIN_EVERY_S * len(UR5_LOCAL_MIN_POSITIONS), _local_min_check,
                                  _local_min_plot,
                                  comparison=("fixed dt2 = 0.02 s", ['horizon.mode="fixed"',
                                                                      "horizon.fixed_dt2_s=0.02"])),
        "self_collision": Scenario("self_collision", "Fig. 8, UR5", _ur5_collision_goals, 8.0, _ur5_collision_check,
                                   _ur5_collision_plot, overrides=["safety.self_brake=false",  # as the FR3's
                                                                   "cost.self_distance.enabled=false"]),
        "obstacle_crossing": Scenario("obstacle_crossing", "not in the paper, UR5", _ur5_hold_start_goals, 6.0,
                                      _ur5_cross_check,
                                      _obstacle_plot(UR5_CROSS_SCENE, "obstacle_crossing (UR5): a sphere crosses at "
                                                     "0.3 m/s", "ur5"), scene=UR5_CROSS_SCENE),
        "obstacle_field": Scenario("obstacle_field", "not in the paper, UR5", _ur5_box_goals, 8.0, _ur5_field_check,
                                   _obstacle_plot(UR5_FIELD_SCENE, "obstacle_field (UR5): 16 static obstacles", "ur5"),
                                   scene=UR5_FIELD_SCENE),
        "obstacle_goal_inside": Scenario("obstacle_goal_inside", "not in the paper, UR5", _ur5_inside_goals, 6.0,
                                         _ur5_inside_check,
                                         _obstacle_plot(UR5_INSIDE_SCENE, "obstacle_goal_inside (UR5): the goal "
                                                        "inside a sphere", "ur5"), scene=UR5_INSIDE_SCENE),
    },
}


def scenario_for(name: str, robot: str) -> Scenario:
    """Scenario ``name`` as it runs on arm ``robot`` (``model.robot``): the FR3's own, or its variant for another
    arm (ARM_SCENARIOS); a ConfigError naming model.robot and what runs on it otherwise."""
    if name not in SCENARIOS:
        raise ConfigError("scenario", name, f"one of {sorted(SCENARIOS)}")
    if robot == "fr3":
        return SCENARIOS[name]
    variants = ARM_SCENARIOS.get(robot, {})
    if name not in variants:
        raise ConfigError("model.robot", robot, f'"fr3" for scenario {name!r} (built for the FR3); on {robot!r} '
                          f"the scenarios are {sorted(variants) or 'none'}")
    return variants[name]


# The obstacle scenarios fail with the collision cost off (tests/test_scenarios_obstacles.py).
OBSTACLE_TERM_OFF = "cost.collision.enabled=false"


# Each constraint scenario's own cost term, as the override that switches it off: with it off the scenario fails
# (tests/test_scenarios.py; numbers in docs/scenarios.md).
OWN_TERM_OFF = {"joint_limit_yaw": "cost.limits.enabled=false",
                "workspace_boundary": "cost.manipulability.enabled=false",
                "self_collision": "cost.self_collision.enabled=false"}
# What else must be off beside it: the solver's stop bound (mppi.stop_bound) is the robot's joint guard made
# stricter and planned with, so it too keeps joints off their limits (with eq. 32 off and the bound on,
# joint_limit_yaw passed; docs/scenarios.md); the check that eq. 32 does its own work turns both off.
ALSO_OFF = {"joint_limit_yaw": ("mppi.stop_bound=false",)}


def own_term_off(name: str) -> list[str]:
    """The overrides that switch scenario ``name``'s own cost term off (OWN_TERM_OFF, ALSO_OFF)."""
    return [OWN_TERM_OFF[name], *ALSO_OFF.get(name, ())]


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ConfigError("--plot", "matplotlib",
                          "matplotlib installed (a dependency of simppi): pip install -e .") from exc
    return plt


def _save(fig, path: str, title: str) -> None:
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def _write_goals(goals: list[dict], path: Path) -> None:
    lines = []
    for g in goals:
        lines += ["[[goal]]", f"t = {g['t']!r}", f"position = {g['position']!r}", f"quaternion = {g['quaternion']!r}",
                  ""]
    path.write_text("\n".join(lines))


def _write_scene(scene: list[dict], path: Path) -> None:
    lines = []
    for ob in scene:
        lines.append("[[obstacle]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in ob.items()]
        lines.append("")
    path.write_text("\n".join(lines))


def _run(sc: Scenario, mode: str, device: str, overrides: list[str], tmp: Path, tag: str) -> tuple[dict, dict]:
    trace_path = tmp / f"{sc.name}_{tag}.npz"
    if mode == "lockstep":
        return _run_in_process(sc, device, overrides, trace_path)
    goals = tmp / f"{sc.name}_{tag}_goals.toml"
    _write_goals(sc.goals(), goals)
    scene = []
    if sc.scene is not None:
        scene_path = tmp / f"{sc.name}_{tag}_scene.toml"
        _write_scene(sc.scene, scene_path)
        scene = [f"robot.scene={json.dumps(str(scene_path))}"]
    summary = run_loopback(LoopbackOptions(mode=mode, duration_s=sc.duration_s, goals_file=str(goals), device=device,
                                           overrides=[*sc.overrides, *scene, *overrides], trace=str(trace_path),
                                           quiet=True))
    with np.load(trace_path) as f:
        trace = {k: f[k] for k in f.files}
    return summary, trace


def _run_in_process(sc: Scenario, device: str, overrides: list[str], trace_path: Path) -> tuple[dict, dict]:
    """The scenario through RobotLoop's tick over the in-process link (lockstep); the trace is saved as the robot
    saves it (``simppi-robot --trace``)."""
    from harness.closed_loop import run_in_process
    from solver_side.planner import resolve_device

    cfg = load_config(overrides=[*sc.overrides, *overrides])
    model = build_arm(cfg.model)
    schedule = GoalSchedule([Goal(g["t"], g["position"], g["quaternion"]) for g in sc.goals()])
    world = _scene_world(sc.scene) if sc.scene is not None else None
    run = run_in_process(cfg, model, schedule, sc.duration_s, device=resolve_device(device), world=world)
    np.savez(trace_path, **run.loop.trace)
    return run.summary, dict(run.loop.trace)


def run_scenario(name: str, mode: str = "lockstep", device: str = "auto", overrides: list[str] | None = None,
                 plot: str | None = None, keep_trace: str | None = None, comparison: bool = True,
                 duration_s: float | None = None) -> dict:
    """Run one scenario; returns {"scenario", "summary", "checks", "passed", ["comparison"]}. ``duration_s``: a
    shorter (or longer) run than the scenario's own. With ``model.robot`` another arm (an override), the scenario's
    variant for that arm (:func:`scenario_for`)."""
    sc = scenario_for(name, load_config(overrides=list(overrides or [])).model.robot)
    if duration_s is not None:
        sc = dataclasses.replace(sc, duration_s=float(duration_s))
    overrides = list(overrides or [])
    with tempfile.TemporaryDirectory(prefix="simppi-scenario-") as tmp_name:
        tmp = Path(tmp_name)
        summary, trace = _run(sc, mode, device, overrides, tmp, "main")
        checks = sc.check(summary, trace, load_config(overrides=[*sc.overrides, *overrides]))
        result = {"scenario": name, "figure": sc.figure, "mode": mode, "summary": summary,
                  "checks": [c._asdict() for c in checks],
                  "passed": all(c.passed for c in checks if c.passed is not None) and summary["aborted"] is None}
        other = None
        if sc.comparison and comparison:
            label, extra = sc.comparison
            other_summary, other_trace = _run(sc, mode, device, [*overrides, *extra], tmp, "comparison")
            result["comparison"] = {"label": label, "overrides": extra, "summary": other_summary,
                                    "checks": [c._asdict() for c in sc.check(
                                        other_summary, other_trace,
                                        load_config(overrides=[*sc.overrides, *overrides, *extra]))]}
            other = (label, other_trace)
        if keep_trace:
            Path(keep_trace).mkdir(parents=True, exist_ok=True)
            for f in tmp.glob("*.npz"):
                shutil.copy(f, Path(keep_trace) / f.name)
        if plot:
            if other is not None:
                sc.plot(summary, trace, plot, other)
            else:
                sc.plot(summary, trace, plot)
    return result


def format_result(result: dict) -> str:
    lines = [f"== scenario {result['scenario']} ({result['figure']}), {result['mode']} ==",
             format_summary(result["summary"]),
             "(the table reports every goal; the check lines below are the scenario's own criteria, and not "
             "every scenario's goal is meant to be reached: an unreachable target, a goal inside an obstacle, a "
             "pose only self-collision reaches, a yaw step held 3 s)"]
    for c in result["checks"]:
        mark = "INFO" if c["passed"] is None else ("PASS" if c["passed"] else "FAIL")
        lines.append(f"{mark} {c['name']}: {c['detail']}")
    if "comparison" in result:
        comp = result["comparison"]
        lines.append(f"-- also run with {comp['label']} (reported, not a pass criterion):")
        for c in comp["checks"]:
            lines.append(f"   {'reached' if c['passed'] else 'NOT reached' if c['passed'] is not None else ''} "
                         f"{c['name']}: {c['detail']}")
    lines.append(f"RESULT {result['scenario']}: {'PASS' if result['passed'] else 'FAIL'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="simppi-scenario", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", choices=sorted(SCENARIOS), help="which scenario")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep", help="robot clock (default "
                   "lockstep)")
    p.add_argument("--device", default="auto", help="solver device (default auto)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides (repeatable)")
    p.add_argument("--json", metavar="PATH", help="write the summary, the checks and the pass/fail result")
    p.add_argument("--plot", metavar="PATH", help="write a PNG plot of the run (needs matplotlib)")
    p.add_argument("--keep-trace", metavar="DIR", help="keep the robot's per-tick traces (.npz) in DIR")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default the scenario's own)")
    p.add_argument("--no-comparison", action="store_true", help="skip the reported second run (local_minimum)")
    args = p.parse_args(argv)
    if args.plot:
        _pyplot()  # fail before running when matplotlib is missing
    if args.duration is not None and not args.duration > 0:
        p.error(f"--duration {args.duration}: expected a number of seconds > 0")
    result = run_scenario(args.name, args.mode, args.device, args.overrides, args.plot, args.keep_trace,
                          not args.no_comparison, args.duration)
    print(format_result(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["passed"] else 1


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()

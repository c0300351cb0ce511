"""What the scenarios' checks measure on a run's trace: link-sphere clearance to the scene's obstacles, the nearest
safe pose of a goal, exact link distances, the joint guard's ticks replayed, the flange's yaw.

Clearance is the smallest signed distance between the solver's link spheres (the plant file, which covers the
plant's collision shapes: docs/collision.md) and any obstacle at its position at that tick, the same distances as
the collision cost's (solver_side.reference.obstacle_distance); the spheres are up to 43 mm fatter than the arm, so
a clearance >= 0 is stricter than 0 contacts.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from robot_side.tracking import ORI_BAND_RAD, POS_BAND_M
from shared.config import Config

SAFE_SEARCH_STEP_M = 0.01  # radial step of the nearest-safe-pose search
SAFE_SEARCH_MAX_M = 0.35
SAFE_SEARCH_IK_STEP_RAD = 0.1  # the search's largest IK step (the goal-time target's is mppi.goal_ik.max_step_rad)


def scene_world(scene: list[dict]):
    """The shared.world.World of a scene's obstacles (what the robot's world holds from t = 0)."""
    from shared.world import World, obstacle

    return World([obstacle(t, f"obstacle[{i}].") for i, t in enumerate(scene)])


def arm_chain(robot: str):
    from shared.arms import arm_description

    return arm_description(robot).model().kinematic_chain()


@functools.cache
def plant_link_spheres(robot: str):
    """The link spheres of arm ``robot``'s shipped plant file, in their joints' frames (read once per process)."""
    from shared.link_spheres import ARMS, joint_frame_spheres, load_link_spheres, plant_spheres_path

    model = ARMS[robot].model()
    return joint_frame_spheres(load_link_spheres(robot, path=plant_spheres_path(robot), model=model), model)


def obstacle_clearance(scene: list[dict], t_s: np.ndarray, q: np.ndarray, robot: str = "fr3") -> np.ndarray:
    """(len(t_s), len(scene)) smallest signed distance [m] of the link spheres of arm ``robot`` (its shipped plant
    file) at q (T, dof) to each obstacle of ``scene`` at p + v t."""
    from solver_side import reference as ref

    spheres = plant_link_spheres(robot)
    world = scene_world(scene)
    centres = ref.arm_sphere_centres(arm_chain(robot), spheres, np.asarray(q, dtype=np.float64))  # (T, S, 3)
    out = np.empty((len(t_s), world.count))
    for o, ob in enumerate(world.obstacles()):
        p = np.asarray(ob.position) + np.asarray(t_s)[:, None] * np.asarray(ob.velocity)  # (T, 3)
        d = ref.obstacle_distance(centres, spheres.radius, ob.kind, p[:, None, :], np.asarray(ob.quaternion),
                                  np.asarray(ob.size))
        out[:, o] = d.min(axis=-1)
    return out


def trace_clearance(scene: list[dict], trace: dict, robot: str, every: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(t, clearance (T, obstacles)) at every ``every``-th tick of the trace and its last."""
    idx = np.union1d(np.arange(0, len(trace["t_s"]), every), [len(trace["t_s"]) - 1])
    return trace["t_s"][idx], obstacle_clearance(scene, trace["t_s"][idx], trace["q"][idx], robot)


def straight_line_clearance(scene: list[dict], q0, q1, points: int = 50, robot: str = "fr3") -> float:
    """The smallest clearance [m] of the straight joint line q0 -> q1 (``points`` points) to the scene at t = 0:
    below 0, the arm cannot reach q1 by that line."""
    f = np.linspace(0.0, 1.0, points)[:, None]
    line = np.asarray(q0)[None, :] + f * (np.asarray(q1) - np.asarray(q0))[None, :]
    return float(obstacle_clearance(scene, np.zeros(points), line, robot).min())


def min_link_distances(trace: dict, every: int, robot: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, the smallest exact distance between the links of arm ``robot``) at every ``every``-th tick."""
    from shared.arms import arm_description
    from shared.self_collision import CollisionChecker

    checker = CollisionChecker(arm_description(robot).model())
    idx = np.arange(0, len(trace["t_s"]), every)
    return trace["t_s"][idx], checker.distances(trace["q"][idx])


def nearest_safe_distance(scene: list[dict], goal_pos, goal_quat, starts, step_m: float = SAFE_SEARCH_STEP_M,
                          max_m: float = SAFE_SEARCH_MAX_M, restarts: int = 6, seed: int = 0,
                          clearance_m: float = 0.0, robot: str = "fr3", cfg: Config | None = None,
                          ik_step_rad: float = SAFE_SEARCH_IK_STEP_RAD) -> tuple[float, np.ndarray]:
    """The nearest safe pose of a goal for arm ``robot``: (d_safe, q_safe). d_safe [m] is the smallest distance from
    the goal position of a configuration that holds the goal's orientation, its position within the band
    (POS_BAND_M, ORI_BAND_RAD) of goal + s u, whose link spheres are clear of every obstacle of ``scene``
    (clearance >= clearance_m at t = 0) and which the arm's self-collision network calls free. Searched on the 26
    directions u of a 3 x 3 x 3 grid and s = 0, step_m, ..., max_m, each target by the goal-time target's damped
    least-squares IK (solver_side.reference.dls_ik: mppi.goal_ik.iterations, damping and
    limit_margin_rad of ``cfg``, default configuration if None; steps of at most ``ik_step_rad``) from
    ``starts`` and ``restarts`` fixed random configurations, with the chain and the network of ``robot``.
    (inf, None) if none is found."""
    from shared.config import load_config
    from shared.self_collision import SelfCollisionNet, weights_path
    from solver_side import reference as ref

    m = (cfg or load_config()).mppi
    chain = arm_chain(robot)
    net = SelfCollisionNet.load(weights_path(robot))
    goal_pos = np.asarray(goal_pos, dtype=np.float64)
    goal_rot = ref.quat_wxyz_matrix(np.asarray(goal_quat, dtype=np.float64))
    dirs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                    dtype=np.float64)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = np.arange(0.0, max_m + 1e-9, step_m)
    targets = (goal_pos + radii[:, None, None] * dirs[None, :, :]).reshape(-1, 3)  # (T, 3)
    margin = m.goal_ik.limit_margin_rad
    lo, hi = chain.lower_rad + margin, chain.upper_rad - margin
    seeds = np.vstack([np.atleast_2d(np.asarray(starts, dtype=np.float64)),
                       np.random.default_rng(seed).uniform(lo, hi, (restarts, chain.dof))])
    q0 = np.repeat(seeds[None], len(targets), axis=0)  # (T, S, dof)
    q = ref.dls_ik(chain, q0, targets[:, None, :], goal_rot, m.goal_ik.iterations, m.goal_ik.damping, ik_step_rad,
                   margin)
    rot, tip, _, _ = ref.forward_kinematics_with_joints(chain, q)
    ok = (np.linalg.norm(targets[:, None, :] - tip, axis=-1) < POS_BAND_M) & (
        np.linalg.norm(ref.rotation_vectors(goal_rot @ rot.swapaxes(-1, -2)), axis=-1) < ORI_BAND_RAD)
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


def position_guard_ticks(trace: dict, cfg: Config) -> int:
    """Ticks on which the robot's joint guard held some joint back from its position limit: the envelope's
    position bound (robot_side.safety.SafetyEnvelope.reference, its stopping-speed term without the speed cap)
    replayed on the trace's state and command. Braking ticks are left out (the guard then bounds the brake)."""
    from robot_side.safety import SafetyEnvelope
    from shared.arms import build_arm

    env = SafetyEnvelope(build_arm(cfg.model), cfg.safety, cfg.robot.period_s)
    a_max, dt = cfg.safety.ddq_max, cfg.robot.period_s
    q, dq = trace["q"], trace["dq"]
    ddq = np.clip(trace["ddq_ref"], -a_max, a_max)
    hi = np.clip((env.stop_speed(env.upper - q) - dq) / dt, -a_max, a_max)
    lo = np.clip((-env.stop_speed(q - env.lower) - dq) / dt, -a_max, a_max)
    held = np.any((ddq > hi) | (ddq < lo), axis=1) & (trace["braking"] == 0)
    return int(np.sum(held))


def yaw(rot: np.ndarray) -> float:
    """Yaw of a pointing-down frame: the angle of its x axis in the base's xy plane."""
    return math.atan2(rot[1, 0], rot[0, 0])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def start_pose(robot: str, start_q=None) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, position) of arm ``robot``'s frame at ``start_q`` (None: the arm's start configuration)."""
    from robot_side.tracking import FrameKinematics
    from shared.arms import arm_description

    arm = arm_description(robot)
    return FrameKinematics(arm.model()).pose(np.asarray(arm.start_q if start_q is None else start_q))


def commanded_and_measured_yaw(scenario, trace: dict) -> tuple[np.ndarray, np.ndarray]:
    """(the commanded yaw per tick: the start's plus its goal's ``yaw_rad``, the measured yaw unwrapped)."""
    steps = np.array([float(g["yaw_rad"]) for g in scenario.goal_specs])
    commanded = yaw(start_pose(scenario.robot, scenario.start_q)[0]) + steps[trace["goal"]]
    return commanded, np.unwrap([yaw(r) for r in trace["rot"]])

"""The arm's self-distance spheres and the sphere pairs that can meet: what the robot's self-distance brake
(robot_side/self_guard.py) checks and the solver's self-distance term (cost.self_distance) keeps clear of, built once
from the model so that the two sides check the same pairs.

The spheres are the arm's link spheres (shared/link_spheres.py): the base file's, which cover the fixed base, and the
plant file's, which cover each moving link's mesh and the shapes the MuJoCo plant collides. A pair of spheres is a
candidate unless both are on one link or one joint (one rigid body), on adjacent joints (the joint between them keeps
them at a fixed overlap: what MuJoCo's parent filter leaves out), or on a link pair the arm's SRDF disables
(``Arm.ignored_collision_pairs``). A link pair whose clearance stays below the margin at every one of SAMPLES seeded
random configurations inside the joint limits is left out too (links whose spheres overlap by construction: the
pair would brake everywhere and tells nothing).

The clearance of two spheres (centres c_a, c_b, radii r_a, r_b) is d_ab = |c_a - c_b| - r_a - r_b [m], < 0 where
they overlap. :func:`chain_frames` and :func:`pair_clearance` are compiled (numba): the robot's guard calls them
inside its 1 kHz tick.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from numba import njit

from shared.errors import ModelError

SAMPLES = 512  # seeded random configurations that find the pairs never clear of the margin
SEED = 0


class SelfSpheres(NamedTuple):
    """The spheres and pairs of the robot's self-distance brake (as the solver's SelfPairs takes them)."""

    frame: np.ndarray  # (S,) each sphere's Pinocchio joint (0: the fixed base)
    centre: np.ndarray  # (S, 3) [m] in that joint's frame
    radius: np.ndarray  # (S,) [m]
    pairs: np.ndarray  # (P, 2) the sphere pairs the guard checks


class ArmSelfSpheres(NamedTuple):
    """:class:`SelfSpheres` with the links they belong to and what the sampling left out."""

    spheres: SelfSpheres
    link: tuple[str, ...]  # (S,) each sphere's link
    left_out: list[tuple[str, str]]  # the link pairs never margin_m clear at SAMPLES configurations


@njit(cache=True)
def chain_frames(q, rot, pos, axis, frames):
    """Forward kinematics of a serial chain of revolute joints (shared.arms.base.KinematicChain, read from the
    Pinocchio model): frames[j + 1] = frames[j] * (rot[j], pos[j]) * Rot(axis[j], q[j]), Rodrigues' formula
    R = I + sin(q) K + (1 - cos(q)) K^2 for the unit axis' cross-product matrix K; frames (nj + 1, 3, 4) as
    [R | p], frames[0] the base (the identity)."""
    for j in range(q.shape[0]):
        x, y, z = axis[j, 0], axis[j, 1], axis[j, 2]
        s, c = np.sin(q[j]), np.cos(q[j])
        t = 1.0 - c
        r00, r01, r02 = c + t * x * x, t * x * y - s * z, t * x * z + s * y
        r10, r11, r12 = t * x * y + s * z, c + t * y * y, t * y * z - s * x
        r20, r21, r22 = t * x * z - s * y, t * y * z + s * x, c + t * z * z
        parent, child = frames[j], frames[j + 1]
        for i in range(3):
            a0 = parent[i, 0] * rot[j, 0, 0] + parent[i, 1] * rot[j, 1, 0] + parent[i, 2] * rot[j, 2, 0]
            a1 = parent[i, 0] * rot[j, 0, 1] + parent[i, 1] * rot[j, 1, 1] + parent[i, 2] * rot[j, 2, 1]
            a2 = parent[i, 0] * rot[j, 0, 2] + parent[i, 1] * rot[j, 1, 2] + parent[i, 2] * rot[j, 2, 2]
            child[i, 3] = parent[i, 0] * pos[j, 0] + parent[i, 1] * pos[j, 1] + parent[i, 2] * pos[j, 2] + parent[i, 3]
            child[i, 0] = a0 * r00 + a1 * r10 + a2 * r20
            child[i, 1] = a0 * r01 + a1 * r11 + a2 * r21
            child[i, 2] = a0 * r02 + a1 * r12 + a2 * r22


@njit(cache=True)
def pair_clearance(frames, joint, centre, radius, pair_a, pair_b, world):
    """(the smallest |c_a - c_b| - r_a - r_b over the pairs [m], its pair's index): each sphere placed by its
    joint's frame (frames[joint]; centre in that joint's frame) into ``world``."""
    for s in range(joint.shape[0]):
        f = frames[joint[s]]
        for k in range(3):
            world[s, k] = f[k, 0] * centre[s, 0] + f[k, 1] * centre[s, 1] + f[k, 2] * centre[s, 2] + f[k, 3]
    best = np.inf
    arg = -1
    for p in range(pair_a.shape[0]):
        a, b = pair_a[p], pair_b[p]
        dx = world[a, 0] - world[b, 0]
        dy = world[a, 1] - world[b, 1]
        dz = world[a, 2] - world[b, 2]
        d = np.sqrt(dx * dx + dy * dy + dz * dz) - radius[a] - radius[b]
        if d < best:
            best = d
            arg = p
    return best, arg


def candidate_pairs(link: tuple[str, ...], joint: np.ndarray, parents, ignored) -> list[tuple[int, int]]:
    """The sphere pairs (i < j) whose links can move against each other: not one link, not one joint (a rigid body),
    not adjacent joints, not a link pair in ``ignored`` (the SRDF's)."""
    ignored = {frozenset(p) for p in ignored}
    out = []
    for i in range(len(link)):
        for j in range(i + 1, len(link)):
            ji, jj = int(joint[i]), int(joint[j])
            if link[i] == link[j] or ji == jj or parents[ji] == jj or parents[jj] == ji:
                continue
            if frozenset((link[i], link[j])) in ignored:
                continue
            out.append((i, j))
    return out


def arm_self_spheres(arm: str, arm_model, margin_m: float) -> ArmSelfSpheres:
    """The self-distance spheres of arm ``arm`` and the pairs that can meet (module docstring).

    ``arm_model``: the arm (shared.arms): its Pinocchio model (whose frames name the links), the kinematic chain read
    from it, its joint limits [rad] and the link pairs it declares never in contact (its SRDF's). ``margin_m``:
    safety.self_margin_m [m], the pairs never this clear are left out. A ModelError for an arm without link spheres,
    a model that is not a serial chain, or spheres with no pair that can meet."""
    from shared.link_spheres import ARMS, base_spheres_path, joint_frame_spheres, load_link_spheres, plant_spheres_path

    if arm not in ARMS:
        raise ModelError(f"unknown arm {arm!r}: expected one of {sorted(ARMS)} (arms with link spheres)")
    model = arm_model.pinocchio_model()
    parents = list(model.parents)
    if parents != [0, *range(model.njoints - 1)]:
        raise ModelError(f"the {arm} model is not a serial chain (joint parents {parents})")
    parts = [joint_frame_spheres(load_link_spheres(arm, path=p, model=model), model)
             for p in (base_spheres_path(arm), plant_spheres_path(arm))]
    link = tuple(name for js in parts for name in js.link)
    joint = np.concatenate([js.joint for js in parts])  # Pinocchio joint of each sphere (0: the base)
    centre = np.ascontiguousarray(np.concatenate([js.centre for js in parts]))  # in that joint's frame [m]
    radius = np.ascontiguousarray(np.concatenate([js.radius for js in parts]))  # [m]
    pairs = candidate_pairs(link, joint, parents, arm_model.ignored_collision_pairs())
    if not pairs:
        raise ModelError(f"the {arm} spheres have no pair of links that can meet")
    kept, left_out = _clear_somewhere(np.array(pairs, dtype=np.int64), link, joint, centre, radius, arm_model,
                                      model.njoints, float(margin_m))
    return ArmSelfSpheres(SelfSpheres(joint, centre, radius, kept), link, left_out)


def _clear_somewhere(pairs: np.ndarray, link, joint, centre, radius, arm_model, njoints: int, margin_m: float):
    """The pairs of links whose clearance (the smallest over their sphere pairs) reaches the margin at some of
    SAMPLES seeded random configurations inside the limits, and the link pairs left out."""
    chain = arm_model.kinematic_chain()
    rot, pos, axis = chain.placement_rot, chain.placement_pos_m, np.ascontiguousarray(chain.axis)
    lower = np.ascontiguousarray(arm_model.limits.lower_rad, dtype=np.float64)
    upper = np.ascontiguousarray(arm_model.limits.upper_rad, dtype=np.float64)
    frames = np.zeros((njoints, 3, 4))
    frames[0, :, :3] = np.eye(3)  # the base's spheres sit in the base frame (joint 0, the universe)
    world = np.zeros_like(centre)
    none = np.zeros(0, dtype=np.int64)  # no pairs: pair_clearance only places the spheres
    names = sorted({(link[a], link[b]) for a, b in pairs})
    group = np.array([names.index((link[a], link[b])) for a, b in pairs])
    rng = np.random.default_rng(SEED)
    best = np.full(len(names), -np.inf)
    r = radius
    for _ in range(SAMPLES):
        chain_frames(np.ascontiguousarray(rng.uniform(lower, upper), dtype=np.float64), rot, pos, axis, frames)
        pair_clearance(frames, joint, centre, radius, none, none, world)
        d = np.linalg.norm(world[pairs[:, 0]] - world[pairs[:, 1]], axis=1) - r[pairs[:, 0]] - r[pairs[:, 1]]
        per_link = np.full(len(names), np.inf)
        np.minimum.at(per_link, group, d)
        np.maximum(best, per_link, out=best)
    never = best < margin_m
    return pairs[~never[group]], [names[i] for i in np.flatnonzero(never)]


@functools.cache
def _config_self_spheres(model_cfg, margin_m: float) -> SelfSpheres:
    from shared.arms import build_arm

    s = arm_self_spheres(model_cfg.robot, build_arm(model_cfg), margin_m).spheres
    return SelfSpheres(s.frame.copy(), s.centre.copy(), s.radius.copy(), s.pairs.copy())


def self_distance_spheres(cfg) -> SelfSpheres | None:
    """The self-distance term's spheres and pairs: the robot's own self-distance brake's (built from the same model
    and safety.self_margin_m, so that the solver keeps clear of exactly the pairs the robot checks); read once per
    process and setting. None when cost.self_distance is off or the arm has no link spheres (planar2)."""
    from shared.link_spheres import ARMS

    if not cfg.cost.self_distance.enabled or cfg.model.robot not in ARMS:
        return None
    return _config_self_spheres(cfg.model, float(cfg.safety.self_margin_m))

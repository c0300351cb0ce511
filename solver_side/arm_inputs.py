"""What a solve reads about the arm besides its chain, loaded once per process and checked against the chain: the
self-collision network (eq. 34), the link spheres of the obstacle collision cost, the robot's stop bound and the
self-distance term's spheres and pairs (the robot brake's: shared/self_spheres.py)."""

from __future__ import annotations

import functools
from typing import NamedTuple

from shared.config import Config
from shared.errors import ConfigError
from shared.link_spheres import ARMS as SPHERE_ARMS
from shared.link_spheres import JointSpheres, joint_frame_spheres, load_link_spheres, plant_spheres_path
from shared.self_collision import SelfCollisionNet, weights_path
from shared.self_spheres import SelfSpheres, self_distance_spheres
from shared.stop_bound import StopBound, solver_bound


@functools.cache
def _load_arm_spheres(arm: str, path: str) -> JointSpheres:
    model = SPHERE_ARMS[arm].model()
    return joint_frame_spheres(load_link_spheres(arm, path=path or plant_spheres_path(arm), model=model), model)


def arm_spheres(cfg: Config) -> JointSpheres | None:
    """The link spheres of the obstacle collision cost, in their parent joints' frames (read once per process):
    ``cost.collision.spheres``, or the shipped file that covers each link's mesh and the plant's primitive shapes
    (shared.link_spheres.plant_spheres_path, docs/collision.md). None when the term is off or the arm has no link
    spheres (planar2), which leaves the term 0."""
    if not cfg.cost.collision.enabled or cfg.model.robot not in SPHERE_ARMS:
        return None
    return _load_arm_spheres(cfg.model.robot, cfg.cost.collision.spheres)


@functools.cache
def _arm_stop_bound(model_cfg, safety, mppi, period_s: float) -> StopBound:
    from shared.arms import build_arm

    return solver_bound(build_arm(model_cfg), safety, mppi, period_s)


def arm_stop_bound(cfg: Config) -> StopBound:
    """The solver's copy of the robot's stop bound (shared.stop_bound.solver_bound) for ``cfg.model``, its safety
    section and mppi.stop_bound_margin_rad / stop_bound_lag_s; computed once per process and configuration (the
    arm's torque capability takes some hundred Pinocchio calls)."""
    return _arm_stop_bound(cfg.model, cfg.safety, cfg.mppi, float(cfg.robot.period_s))


def arm_network(cfg: Config) -> SelfCollisionNet:
    """The self-collision network of eq. 34 for ``cfg.model.robot``: ``cost.self_collision.network``, or the arm's
    shipped file (shared.self_collision.weights_path). An arm without one, or a file recorded for another arm, is a
    ConfigError naming the field."""
    arm, path = cfg.model.robot, cfg.cost.self_collision.network
    if not path and not weights_path(arm).exists():
        raise ConfigError("cost.self_collision.enabled", True, f"false for model.robot = {arm!r}, which has no "
                          "self-collision network (train one: scripts/train_self_collision.py --arm "
                          f"{arm}, then set cost.self_collision.network)")
    net = SelfCollisionNet.load(path or weights_path(arm))
    trained_for = net.metrics.get("arm", "fr3")  # files before the arm was recorded are the FR3's
    if trained_for != arm:
        recorded = "" if "arm" in net.metrics else ", as it records no arm"
        raise ConfigError("cost.self_collision.network", path or str(weights_path(arm)), f"a network trained for "
                          f"model.robot = {arm!r} (this file's is {trained_for!r}{recorded})")
    return net


class ArmInputs(NamedTuple):
    """The arm's data one planner solves with (:func:`arm_inputs`)."""

    net: SelfCollisionNet | None  # eq. 34's network; None: cost.self_collision off
    stop_bound: StopBound | None  # the robot's stop bound, stricter (mppi.stop_bound); None: the paper's samples
    joint_spheres: JointSpheres | None  # the obstacle collision cost's link spheres; None: no such term
    self_spheres: SelfSpheres | None  # the self-distance term's spheres and pairs; None: no such term


def arm_inputs(cfg: Config, dof: int, net: SelfCollisionNet | None = None,
               spheres: JointSpheres | None = None) -> ArmInputs:
    """Each of :class:`ArmInputs` for ``cfg`` and a ``dof``-joint chain: ``net`` and ``spheres`` as given, else
    :func:`arm_network` and :func:`arm_spheres`. A ConfigError naming the field for one that does not fit the
    chain."""
    m, sc = cfg.mppi, cfg.cost.self_collision
    if sc.enabled and net is None:
        net = arm_network(cfg)
    if sc.enabled and net.w1.shape[0] != dof:
        raise ConfigError("cost.self_collision.enabled", True, f"false for a {dof}-joint chain (the "
                          f"network takes {net.w1.shape[0]} joint angles)")
    bound = arm_stop_bound(cfg) if m.stop_bound else None
    if bound is not None and len(bound.upper) != dof:
        raise ConfigError("mppi.stop_bound", True, f"false for a {dof}-joint chain (model.robot = "
                          f"{cfg.model.robot!r} has {len(bound.upper)} joints)")
    js = arm_spheres(cfg) if spheres is None else spheres
    sd = self_distance_spheres(cfg)
    if sd is not None and int(sd.frame.max()) > dof:
        raise ConfigError("cost.self_distance.enabled", True, f"false for a {dof}-joint chain (the "
                          f"{cfg.model.robot} spheres ride on joints up to {int(sd.frame.max())})")
    return ArmInputs(net if sc.enabled else None, bound, js, sd)

"""The device arrays and resolved settings of one planner's solve, allocated once (:class:`SolveBuffers`).

Every stage of a solve (solver_side/stages.py, and the sampling method's own: solver_side/methods) launches its
kernels on these arrays and nothing else; a captured graph keeps their addresses, so none is ever replaced (the
parameters' values may change: ``Planner.set_fine_step``). The batched solve (solver_side/fleet.py) points at each
robot's buffers from one device table.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from shared.config import Config
from shared.arms.base import KinematicChain
from solver_side.arm_inputs import ArmInputs
from solver_side.kernels.layout import result_size
from solver_side.staging import WorldDevice, solve_staging

SAMPLING_BLOCK = 256  # threads per block of the sampling kernels on CUDA
# Lanes per fused rollout block chosen from K at most: a CUDA block has 64 Ki registers, and the rollout holds about
# 100 per thread (93 measured in float32), so 512 lanes would be at the limit and 1024 beyond it.
MAX_ROLLOUT_LANES = 256
# Lanes per block of the collision stage (cost.collision.parallel): one warp. A lane takes obstacles lane, lane + 32,
# ..., so up to 32 obstacles each lane has at most one; 64 lanes would give that up to W_MAX, but a second warp per
# block halves the blocks an SM holds at the stage's registers (docs/collision.md, "The parallel stage")
COLLISION_LANES = 32


def evaluated_steps(cfg: Config) -> np.ndarray:
    """The 0-based steps k whose expensive terms are evaluated (kernels/costs.py strided_weight > 0), ascending: the
    collision stage's rows. Every dt2 step; in the dt1 segment every fine_stride-th step (1-based) and its last."""
    k1, stride = cfg.mppi.fine_steps, cfg.cost.fine_stride
    return np.array([k for k in range(cfg.mppi.steps) if k >= k1 or (k + 1) % stride == 0 or k + 1 == k1],
                    dtype=np.int64)


def rollout_lanes(steps: int, rollout_block_dim: int) -> int:
    """Lanes of a fused rollout + reduction block (one sample): one per step, as a power of two, at least
    mppi.kernels.rollout_block_dim; at most MAX_ROLLOUT_LANES unless rollout_block_dim asks for more (beyond, the lanes
    stride over the steps)."""
    per_step = min(MAX_ROLLOUT_LANES, 1 << max(0, steps - 1).bit_length())
    return max(rollout_block_dim, per_step)


class SolveBuffers:
    """Everything one solve reads and writes on ``device``, and the settings its stages were resolved with.

    Args:
        cfg: the configuration (mppi, horizon, cost).
        chain: the robot's kinematic chain (host).
        device: a resolved Warp device name.
        ks: the kernel set (solver_side.kernels.kernel_set) of the planner's precision.
        arm: the arm's network, stop bound and spheres (solver_side.arm_inputs).
        control_len: M, accelerations sampled per rollout (the method's control steps x dof).
        trajectories: the method's own buffers, name -> shape (``SamplingMethod.buffers``: theta, dtheta).
        in_place: u* overwrites the warm start (else the method shifts it after the update).
        fused: mppi.kernels.fusion is not "off"; per_state_net: mppi.kernels.fusion = "full".
    """

    def __init__(self, cfg: Config, chain: KinematicChain, device: str, ks, arm: ArmInputs, control_len: int,
                 trajectories: dict[str, tuple[int, ...]], in_place: bool, fused: bool, per_state_net: bool) -> None:
        m = cfg.mppi
        self.device, self.kernels = device, ks
        self.dof, self.samples, self.steps, self.control_len = chain.dof, m.samples, m.steps, control_len
        self.fused, self.per_state_net = fused, per_state_net
        self.net_on = arm.net is not None  # the self-collision network's terms (its preactivation unless per state)
        self.informed = m.informed.mode == "on"  # rows 1.. of du: braking and landing (kernels/informed.py)
        self.stop_bound_on = arm.stop_bound is not None  # the samples' first step into the robot's stop bound
        self.block_dim = m.kernels.block_dim  # threads per block of the update and the reduction
        self.rollout_block_dim = m.kernels.rollout_block_dim  # ... of the unfused rollout and the state updates
        self.rollout_lanes = rollout_lanes(m.steps, m.kernels.rollout_block_dim)  # ... of the fused rollout
        # blocks of horizon_sampling_kernel: one on a CPU without Warp's CPU blocks (its one lane computes the
        # horizon once and draws every offset), else enough for one offset per lane
        one_lane = device == "cpu" and not getattr(wp.config, "enable_cpu_blocks", False)
        offsets = m.samples * control_len
        self.sampling_blocks = 1 if one_lane else (offsets + SAMPLING_BLOCK - 1) // SAMPLING_BLOCK
        scalar = ks.dtypes.scalar  # the device arrays' type; the host side stays float64
        n, dof = m.samples, chain.dof
        with wp.ScopedDevice(device):
            self.chain = ks.kinematics.make_chain(chain, device)
            self.cost_params = ks.costs.make_cost_params(cfg)
            self.net_params = ks.self_collision.make_net_params(arm.net, dof, device)
            hidden = self.net_params.b1.shape[0]
            self.net_shared = wp.zeros((2, hidden), dtype=scalar)
            self.net_per_sample = wp.zeros((n, hidden), dtype=scalar)
            # eq. 29's dtheta_goal (cost.damping.about_goal): written by the horizon kernels, read by the cost's
            self.horizon_params = ks.horizon.make_horizon_params(cfg, self.cost_params.damping_ref)
            self.update_params = up = ks.update.UpdateParams()
            up.temperature = m.temperature if m.temperature_mode == "fixed" else m.temperature_relative
            up.relative = int(m.temperature_mode == "relative")
            up.exploration = m.exploration
            up.ddq_max = m.ddq_max
            up.in_place = int(in_place)
            self.sigma = wp.array(np.asarray(m.sigma), dtype=scalar)
            self.sigma_long = wp.array(np.asarray(m.sigma_long), dtype=scalar)
            self.sample_params = ks.sampling.make_sample_params(cfg)
            self.informed_params = ks.informed.make_informed_params(cfg)
            self.stop_bound_params = ks.stop_bound.make_stop_bound_params(arm.stop_bound, device)
            self.guide = wp.zeros(dof, dtype=scalar)  # the informed IK target, or q* (kernels/informed.py, goal_ik)
            self.informed_fractions = wp.array(np.asarray(m.informed.fractions), dtype=scalar)
            self.control_cost = wp.array(np.asarray(m.control_cost), dtype=scalar)
            self.seed = wp.array(np.array([m.seed, 0], dtype=np.int32), dtype=wp.int32)  # the sampler's seed, counter
            self.result = wp.zeros(result_size(dof), dtype=scalar)
            self.u = wp.zeros(control_len, dtype=scalar)  # warm start of the next solve
            self.u_star = wp.zeros(control_len, dtype=scalar)  # eq. 25's u* of the last solve
            self.du = wp.zeros((n, control_len), dtype=scalar)
            self.theta = self.dtheta = None  # (N, K, dof) predicted trajectories, where a method writes them
            for name, shape in trajectories.items():
                setattr(self, name, wp.zeros(shape, dtype=scalar))
            self.step_time = wp.zeros(m.steps, dtype=scalar)
            self.terms = wp.zeros((n, m.steps, ks.costs.N_TERMS), dtype=scalar)
            self.term_totals = wp.zeros((n, ks.costs.N_TERMS), dtype=scalar)
            self.costs = wp.zeros(n, dtype=scalar)
            self.compensated = wp.zeros(n, dtype=scalar)
            self.weights = wp.zeros(n, dtype=scalar)
            # the measured state and the world: one staging buffer, one copy in (solver_side/staging.py); on the
            # CPU with fusion on the kernels read the host's views themselves (no copy in)
            self.staging = solve_staging(ks, dof, device, separate=not (fused and device == "cpu"))
            self.state = self.staging.device["state"]
            self.world_device = WorldDevice(*(self.staging.device[f] for f in WorldDevice._fields))
            # the obstacle collision cost: the arm's spheres and references to the world and the step times
            self.spheres = ks.collision.ArmSpheres(arm.joint_spheres, chain) if arm.joint_spheres is not None \
                else None
            # cost.collision.parallel: the term in its own stage over the evaluated steps (those with a stride
            # weight, the stage's rows), a lane per obstacle; "auto" = on CUDA only (docs/collision.md)
            par = cfg.cost.collision.parallel
            evaluated = evaluated_steps(cfg)
            sd = arm.self_spheres  # the self-distance term (cost.self_distance; not in the paper)
            self.collision = ks.collision.make_collision_params(
                cfg, self.spheres, self.world_device, self.step_time, device,
                parallel=par == "on" or (par == "auto" and device != "cpu"), samples=n, evaluated=evaluated,
                self_spheres=ks.self_distance.SelfPairs(*sd, chain) if sd is not None else None)
        self.collision_parallel = bool(self.collision.parallel)  # False also when the term is off or has no spheres
        self.collision_steps = len(evaluated)  # K_eval: the stage's rows per sample
        self.collision_lanes = COLLISION_LANES
        if self.collision_parallel:  # built and loaded now, not when the first obstacle comes (or inside a capture)
            wp.load_module(ks.collision_stage, device=device, block_dim=self.collision_lanes)
        # a CUDA kernel writes pinned host memory directly (update_host_kernel)
        self.result_host = wp.zeros(result_size(dof), dtype=scalar, device="cpu", pinned=device != "cpu")
        # fused: the update kernel writes the host's buffer itself where the device can reach it (pinned memory on a
        # CUDA device with unified addressing, which Warp checks); otherwise the result is copied out as unfused
        self.result_direct = fused and wp.can_access(device, self.result_host)

    def trajectories(self) -> None:
        """theta and dtheta allocated where the method has none (single-instance sampling's trajectory stage
        alone, which the solve never runs)."""
        if self.theta is None:
            with wp.ScopedDevice(self.device):
                shape, scalar = (self.samples, self.steps, self.dof), self.kernels.dtypes.scalar
                self.theta = wp.zeros(shape, dtype=scalar)
                self.dtheta = wp.zeros(shape, dtype=scalar)

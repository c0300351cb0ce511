"""Many robots, one solver: a batched MPPI solve of M robots on one Warp device (robots x samples).

Each robot has a :class:`~solver_side.planner.Planner` of its own: its own device arrays (state, world, warm start,
sampler seed and counter, goal-time target q*, result buffer), its own parameters (the horizon's dt1, which
``mppi.slow_step_factor`` changes per robot) and its own goal-time IK. A batched solve launches each stage once
for all robots, the same kernels as a single solve with a robot index in front (``*_batch_kernel`` in
solver_side/kernels, each calling the same function the single-robot kernel calls, on robot r's arrays, picked from
an array of :class:`~solver_side.kernels.robots.RobotArrays`). So robot r's answer is its single-robot solve's, bit
for bit on the CPU in float64 (tests/test_fleet.py), whichever other robots share the batch.

Only the robots named in :meth:`FleetPlanner.optimize` are solved; the others are masked (``active[r] = 0`` on the
device, read by every batched kernel), so their warm start and sampler counter stay as they are: a robot whose state
did not arrive this tick is neither delayed nor changed by the others' solve. The mask, like everything else that
changes per solve, is in device arrays, so with graphs on the batched solve is captured once and replayed.

Supported: ``mppi.method = "single_instance"`` with ``mppi.kernels.fusion`` on, full or auto (the solver's defaults);
the baselines and the unfused stages are single-robot only (a ConfigError says so).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from shared.config import Config
from shared.errors import ConfigError
from shared.link_spheres import JointSpheres
from shared.arms.base import KinematicChain
from shared.self_collision import SelfCollisionNet
from solver_side.buffers import SAMPLING_BLOCK, SolveBuffers
from solver_side.methods import Stage
from solver_side.planner import PlanResult, Planner

MAX_ROBOTS = 64  # robots one batched solve serves (server.robots): the session table holds as many clients


class FleetPlanner:
    """M single-instance MPPI planners solved as one batch on one Warp device.

    Args:
        cfg: the configuration (every robot the same arm and settings; its own state, goal and world).
        chain: the robot's kinematic chain.
        robots: M, 1..MAX_ROBOTS.
        device: a resolved Warp device name.
        net, spheres: as for :class:`Planner` (loaded once, shared by the robots' planners).
    """

    def __init__(self, cfg: Config, chain: KinematicChain, robots: int, device: str = "cpu",
                 net: SelfCollisionNet | None = None, spheres: JointSpheres | None = None) -> None:
        if not isinstance(robots, int) or isinstance(robots, bool) or not 1 <= robots <= MAX_ROBOTS:
            raise ConfigError("server.robots", robots, f"an integer in 1..{MAX_ROBOTS}")
        m = cfg.mppi
        if m.method != "single_instance":
            raise ConfigError("mppi.method", m.method, "'single_instance' when server.robots > 1 (the batched "
                              "solve has single-instance sampling only)")
        if m.kernels.fusion == "off":
            raise ConfigError("mppi.kernels.fusion", m.kernels.fusion, "'auto', 'on' or 'full' when server.robots > 1 "
                              "(the batched "
                              "solve runs the fused stages only)")
        self.cfg = cfg
        self.device = device
        self.robots = robots
        first = Planner(cfg, chain, device, net=net, spheres=spheres)
        self.planners = [first] + [Planner(cfg, chain, device, net=first.net, spheres=first.joint_spheres)
                                   for _ in range(robots - 1)]
        p = first
        self.dof, self.samples, self.steps = p.dof, p.samples, p.steps
        self.precision = p.precision
        self.kernels = ks = p.kernels
        self.uses_graph = p.uses_graph
        self.collision_parallel = p.collision_parallel
        with wp.ScopedDevice(device):
            self._robots = wp.array([self._robot_arrays(q.buffers) for q in self.planners],
                                    dtype=ks.robots.RobotArrays)
            self._hps = wp.empty(robots, dtype=ks.horizon.HorizonParams)
            self._sps = wp.empty(robots, dtype=ks.sampling.SampleParams)
            # which robots this solve serves: the host's view, copied in with the states where the device cannot
            # read it (CUDA, pinned); on the CPU the kernels read it in place
            self._active = wp.zeros(robots, dtype=wp.int32)
            self._active_host = wp.zeros(robots, dtype=wp.int32, device="cpu", pinned=device != "cpu") \
                if device != "cpu" else self._active
        self._active_view = self._active_host.numpy()
        self._refresh_params()
        self._stages = self._build_stages()
        self._graph = None
        self.solves = 0  # batched solves run

    def _robot_arrays(self, q: SolveBuffers):
        a = self.kernels.robots.RobotArrays()
        a.state, a.seed, a.step_time, a.result, a.result_host = q.state, q.seed, q.step_time, q.result, q.result_host
        a.du, a.u, a.u_star, a.guide = q.du, q.u, q.u_star, q.guide
        a.net_shared, a.net_per_sample = q.net_shared, q.net_per_sample
        a.terms, a.term_totals, a.costs, a.compensated, a.weights = q.terms, q.term_totals, q.costs, q.compensated, \
            q.weights
        a.damping_ref = q.cost_params.damping_ref
        w = q.collision
        a.world_count, a.world_kind, a.world_position, a.world_quaternion, a.world_size, a.world_velocity = \
            w.count, w.kind, w.position, w.quaternion, w.size, w.velocity
        a.stage_cost = w.stage_cost
        return a

    def _refresh_params(self) -> None:
        """The robots' horizon and sampling parameters (values: dt1 changes per robot) into their device rows."""
        for dst, name in ((self._hps, "horizon_params"), (self._sps, "sample_params")):
            src = wp.array([getattr(q.buffers, name) for q in self.planners], dtype=dst.dtype, device=self.device)
            wp.copy(dst, src)

    def _build_stages(self) -> tuple[Stage, ...]:
        """The batched solve, as Planner.stages groups a single one: (copy in), horizon + sampling, (informed rows),
        cost (with its preactivation), (collision, before the cost), update into each robot's host buffer."""
        p, ks, dev, r = self.planners[0].buffers, self.kernels, self.device, self.robots
        stages = []
        staged = [q.buffers.staging for q in self.planners if q.buffers.staging.separate]
        if staged or self._active is not self._active_host:
            def copy_in():
                for s in staged:
                    s.copy_in()
                if self._active is not self._active_host:
                    wp.copy(self._active, self._active_host)

            stages.append(Stage("copy in", copy_in, ()))
        blocks = p.sampling_blocks

        def horizon_sampling():  # eq. 26-27 and the samples, every robot's
            wp.launch_tiled(ks.sampling.horizon_sampling_batch_kernel, dim=[r, blocks],
                            inputs=[p.chain, self._hps, self._robots, self._active, p.sigma, p.sigma_long,
                                    self._sps, blocks], block_dim=SAMPLING_BLOCK, device=dev)
            if p.informed:
                wp.launch(ks.informed.informed_batch_kernel, dim=r,
                          inputs=[p.chain, p.informed_params, self._robots, self._active, p.informed_fractions],
                          device=dev)
            if p.stop_bound_on:  # every robot's samples into the stop bound (kernels/stop_bound.py)
                wp.launch(ks.stop_bound.stop_bound_batch_kernel, dim=(r, self.samples, p.dof),
                          inputs=[p.stop_bound_params, self._robots, self._active], device=dev, block_dim=256)

        informed = (ks.informed.informed_batch_kernel.key,) if p.informed else ()
        bounded = (ks.stop_bound.stop_bound_batch_kernel.key,) if p.stop_bound_on else ()
        stages.append(Stage("horizon + sampling", horizon_sampling,
                            (ks.sampling.horizon_sampling_batch_kernel.key, *informed, *bounded)))
        if self.collision_parallel:
            def collision():
                wp.launch_tiled(ks.collision_stage.collision_stage_batch_kernel, dim=[r, self.samples,
                                                                                      p.collision_steps],
                                inputs=[p.chain, p.collision, self._robots, self._active],
                                block_dim=p.collision_lanes, device=dev)

            stages.append(Stage("collision", collision, (ks.collision_stage.collision_stage_batch_kernel.key,)))
        pre = p.net_on and not p.per_state_net
        lanes = p.rollout_lanes

        def cost():
            if pre:
                wp.launch(ks.self_collision.rollout_preactivation_batch_kernel,
                          dim=(r, self.samples, p.net_per_sample.shape[1]),
                          inputs=[p.net_params, self._robots, self._active], device=dev, block_dim=256)
            wp.launch_tiled(ks.rollout.rollout_reduce_batch_kernel, dim=[r, self.samples],
                            inputs=[p.chain, p.cost_params, p.net_params, p.collision, self._robots,
                                    self._active, int(p.per_state_net), p.control_cost, p.update_params],
                            block_dim=lanes, device=dev)

        first = (ks.self_collision.rollout_preactivation_batch_kernel.key,) if pre else ()
        stages.append(Stage("cost", cost, (*first, ks.rollout.rollout_reduce_batch_kernel.key)))

        def update():
            wp.launch_tiled(ks.update.update_host_batch_kernel, dim=[r, p.control_len],
                            inputs=[self._robots, self._active, p.update_params], block_dim=p.block_dim,
                            device=dev)

        stages.append(Stage("update", update, (ks.update.update_host_batch_kernel.key,)))
        direct = [q.buffers.result_direct for q in self.planners]
        if not all(direct):  # a device that cannot write the host's buffer: one copy out per robot
            def copy_out():
                for q in self.planners:
                    copy_out(q.buffers)

            stages.append(Stage("copy out", copy_out, ()))
        return tuple(stages)

    def stages(self) -> list[Stage]:
        """The operations of a batched solve, in order."""
        return list(self._stages)

    # -- per robot -------------------------------------------------------------------------------------------------

    def set_state(self, robot: int, q, dq, goal_pos, goal_rot, goal_vel=None) -> None:
        """Stage robot ``robot``'s measured state and goal (Planner.set_state)."""
        self.planners[robot].set_state(q, dq, goal_pos, goal_rot, goal_vel)

    def set_world(self, robot: int, rows: np.ndarray, rev: int = 0) -> None:
        """Stage robot ``robot``'s world (Planner.set_world)."""
        self.planners[robot].set_world(rows, rev)

    def reset(self, robot: int) -> None:
        """Forget robot ``robot``'s warm start and rewind its sampler (Planner.reset); the others keep theirs."""
        self.planners[robot].reset()

    def action(self, robot: int) -> PlanResult:
        """Robot ``robot``'s result of the last batched solve that served it."""
        return self.planners[robot].action()

    def fine_step_s(self, robot: int) -> float:
        return self.planners[robot].fine_step_s

    def set_fine_step(self, robot: int, dt1_s: float) -> None:
        """Robot ``robot`` plans with fine steps of ``dt1_s`` from its next solve on (Planner.set_fine_step): its
        parameters' device row is rewritten (a captured graph reads it there; nothing is captured again)."""
        before = self.planners[robot].fine_step_s
        self.planners[robot].set_fine_step(dt1_s)
        if self.planners[robot].fine_step_s != before:
            self._refresh_params()

    # -- the batched solve -----------------------------------------------------------------------------------------

    def optimize(self, robots: Sequence[int]) -> None:
        """One batched solve of the robots in ``robots`` (each at most once; the others are left as they are).

        A robot whose goal changed solves its q* first (Planner.solve_goal_ik, its own plain launches); then every
        stage is one launch for all M robots, the inactive ones masked. With graphs on, the first batched solve
        runs as plain launches and is captured; every later one is a replay."""
        view = self._active_view
        view[:] = 0
        for r in robots:
            if not 0 <= r < self.robots:
                raise IndexError(f"robot {r}: expected one of 0..{self.robots - 1}")
            if view[r]:
                raise ValueError(f"robot {r} named twice in one batched solve")
            view[r] = 1
        for r in robots:
            q = self.planners[r]
            if q.goal_ik.pending:
                q.solve_goal_ik()
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            for stage in self._stages:
                stage.issue()
            if self.uses_graph:
                with wp.ScopedCapture(device=self.device) as capture:
                    for stage in self._stages:
                        stage.issue()
                self._graph = capture.graph
        if self.device != "cpu":
            wp.synchronize_device(self.device)
        self.solves += 1

    def solve(self, states: dict[int, tuple]) -> dict[int, PlanResult]:
        """set_state for each robot of ``states`` (robot -> (q, dq, goal_pos, goal_rot[, goal_vel])), one batched
        solve of them, and their results."""
        for r, s in states.items():
            self.set_state(r, *s)
        self.optimize(list(states))
        return {r: self.action(r) for r in states}

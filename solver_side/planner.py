"""The MPPI planner: allocate once, then set_state / optimize / action.

``mppi.method`` picks the sampling: the paper's single-instance sampling (Algorithm 2), or the baselines in the same
kernels and cost, conventional MPPI (Algorithm 1) and spline sampling; each is a module of solver_side/methods that
declares its control steps and its buffers and builds its own stages (state update, collision, cost) on the solve's
buffers (solver_side/buffers.py), put into the stage list once (solver_side/stages.py).

Around the planner: solver_side/device.py resolves the device and precision, solver_side/arm_inputs.py loads the
arm's network, spheres and stop bound, solver_side/staging.py stages the state and the world, and
solver_side/goal_target.py solves the goal-time target q* (mppi.goal_ik.mode).

Everything that changes per solve (state, goal, dt2, warm start, the sampler's seed and counter) lives in device
arrays, so one solve is a fixed sequence of operations: on CUDA it is captured once into a graph and each solve is
one replay (a pinned host-to-device copy, the kernels, and with ``mppi.kernels.fusion = "off"`` a device-to-host copy);
nothing is allocated after the first solve. The CPU runs the same operations as plain launches (``mppi.kernels.graph``).
With ``cost.collision.parallel`` on (CUDA's default) there are two such sequences, with and without the
"collision" stage, and two graphs: a solve whose world holds no obstacle runs the one without.

``mppi.kernels.fusion`` picks the kernels of a solve (:meth:`Planner.stages`, built by solver_side/stages.py): "off",
one kernel per stage of the paper's Table I (horizon, sampling, rollout, reduce, update) and a copy each way; "on",
horizon + sampling is one kernel, the rollout reduces its own samples (eq. 18, 24), the update kernel writes the
result straight into the host's pinned buffer, and on the CPU the state buffer is the kernels' own (no copy in);
"full", also the self-collision network evaluated per predicted state instead of after a preactivation kernel;
"auto", "on" on every device (on an H100 the fused solve took 0.841-0.853 of the unfused one's p50 in float32:
BENCHMARKS.md).

``mppi.kernels.precision`` picks the kernel set (float32 or float64, the same kernel source: solver_side.kernels) at
construction; every device array has that set's scalar type. The host side stays float64: the state is converted
once when staged into the host buffer, the result once when read (``action``), and the diagnostic copies return
float64 arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import warp as wp

from shared.config import Config
from shared.cost_terms import TERM_NAMES
from shared.errors import ConfigError
from shared.link_spheres import JointSpheres
from shared.arms.base import KinematicChain
from shared.self_collision import SelfCollisionNet
from solver_side.arm_inputs import arm_inputs
from solver_side.buffers import SolveBuffers
from solver_side.device import resolve_precision
from solver_side.goal_target import GoalIk, GoalTarget
from solver_side.kernels import kernel_set
from solver_side.kernels.layout import (RESULT_DT2, RESULT_E_CUR, RESULT_ESS, RESULT_FINITE, RESULT_HORIZON,
                                        RESULT_LAMBDA, RESULT_MIN_COST)
from solver_side.kernels.self_collision import MAX_DOF
from solver_side.methods import Stage, sampling_method
from solver_side.staging import StagedInputs
from solver_side.stages import build_stages


class PlanResult(NamedTuple):
    """What one solve returns."""

    ddq: np.ndarray  # (dof,) optimal joint acceleration u* [rad/s^2]
    e_cur: float  # eq. 26 on the measured state
    dt2_s: float  # eq. 27
    horizon_s: float  # t_K, the predicted time span [s]
    min_cost: float  # min_n S~_n
    finite: bool  # some sample had a finite cost
    ess: float = 0.0  # effective sample size (sum w)^2 / sum w^2 of eq. 25's weights, in [1, N] (0: none finite)
    temperature: float = 0.0  # the lambda eq. 25 used (mppi.temperature_mode)


class Planner:
    """Single-instance MPPI on one Warp device.

    Args:
        cfg: the configuration (sections mppi, horizon, cost).
        chain: the robot's kinematic chain (``FR3().kinematic_chain()``, any arm's likewise).
        device: a Warp device name ("cpu", "cuda:0", ...), already resolved.
        net: the self-collision network; by default :func:`~solver_side.arm_inputs.arm_network`
            (``cost.self_collision.network``, or the arm's shipped file) when that term is enabled.
        spheres: the arm's link spheres for the obstacle collision cost, in their joints' frames; by default
            :func:`~solver_side.arm_inputs.arm_spheres` (``cost.collision.spheres`` or the shipped plant-covering
            file).

    Its device arrays are :attr:`buffers` (solver_side.buffers.SolveBuffers), which the stages read.
    """

    def __init__(self, cfg: Config, chain: KinematicChain, device: str = "cpu",
                 net: SelfCollisionNet | None = None, spheres: JointSpheres | None = None) -> None:
        m = cfg.mppi
        self.cfg = cfg
        self.device = device
        self.dof = chain.dof
        self.samples = m.samples
        self.steps = m.steps
        self.method = m.method
        self.sampling_method = method = sampling_method(m.method)  # its control steps, buffers and stages
        self.control_len = method.control_steps(m) * self.dof  # M accelerations sampled per rollout
        self.uses_graph = m.kernels.graph == "on" or (m.kernels.graph == "auto" and device != "cpu")
        # "auto" = "on" on every device: on an H100 the fused solve took 0.853 of the unfused one's p50 (float32),
        # "full" 1.147 (BENCHMARKS.md, GPU section); tests/test_fusion.py runs every fused kernel on both devices
        self.fused = m.kernels.fusion in ("on", "full", "auto")
        # the network's first layer per predicted state (no preactivation kernel): fusion "full" only
        self.per_state_net = m.kernels.fusion == "full"
        self.precision = resolve_precision(m.kernels.precision, device)
        self.kernels = kernel_set(self.precision)  # every kernel and device type of the solve, one precision
        self._np_scalar = self.kernels.dtypes.np_scalar
        for name in ("sigma", "sigma_long", "control_cost"):
            if len(getattr(m, name)) != self.dof:
                raise ConfigError(f"mppi.{name}", getattr(m, name), f"{self.dof} values, one per joint")
        if self.dof > MAX_DOF:
            raise ConfigError("model", chain.dof, f"a chain of at most {MAX_DOF} joints")
        arm = arm_inputs(cfg, self.dof, net, spheres)
        self.net = arm.net  # eq. 34's network (None: cost.self_collision off)
        self.stop_bound = arm.stop_bound  # the robot's stop bound, stricter (mppi.stop_bound; None: off)
        self.joint_spheres = arm.joint_spheres  # the obstacle cost's spheres (the reference's form)
        self.self_spheres = arm.self_spheres  # the self-distance term's spheres and pairs (the reference's form)
        self.buffers = b = SolveBuffers(cfg, chain, device, self.kernels, arm, self.control_len,
                                        method.buffers(self.samples, self.steps, self.dof),
                                        in_place=not method.shift_warm_start, fused=self.fused,
                                        per_state_net=self.per_state_net)
        self.spheres = b.spheres  # the kernels' form of joint_spheres (None: none)
        self.world_device = b.world_device
        self.collision_parallel = b.collision_parallel  # False also when the term is off or has no spheres
        self.collision_steps = b.collision_steps  # K_eval: the collision stage's rows per sample
        self.collision_lanes = b.collision_lanes
        self.goal_ik = GoalIk(cfg, chain, b)  # q* (mppi.goal_ik.mode), solved into b.guide per goal
        self.staged = StagedInputs(b.staging, self.dof)  # what set_state and set_world write
        self._result_view = b.result_host.numpy()
        # what every solve issues, in order (stages): without and, where the collision stage exists, with it; a solve
        # picks by the staged world's count (set_world), and with graphs on each list is its own captured graph
        self._stages = build_stages(b, method, False)
        self._stages_collision = build_stages(b, method, True) if self.collision_parallel else self._stages
        self._graphs: dict[bool, object] = {}

    # -- the planner interface -------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the warm start (u*_prev = 0) and rewind the sample stream to the configured seed's start, so
        that a new session draws the same samples whatever ran before it (e.g. the start-up warm-up solve)."""
        self.buffers.u.zero_()
        self.buffers.seed.assign(np.array([self.cfg.mppi.seed, 0], dtype=np.int32))
        self.goal_ik.reset()  # a new session solves q* again from its own first state (mppi.goal_ik.mode)

    def set_state(self, q: np.ndarray, dq: np.ndarray, goal_pos: np.ndarray, goal_rot: np.ndarray,
                  goal_vel: np.ndarray | None = None) -> None:
        """Stage the measured state and the goal (position [m], rotation matrix) for the next solve; ``goal_vel``
        (6: linear [m/s], angular [rad/s], base frame; None: at rest) is the velocity of a moving goal, along which
        the cost takes each prediction step's goal (cost.tracking.lookahead_s)."""
        moving = self.staged.set_state(q, dq, goal_pos, goal_rot, goal_vel)
        # a moving goal gets no q*, and the kernels leave its guide and informed rows out, unless
        # mppi.goal_ik.moving_goal_guide
        self.goal_ik.note_goal(goal_pos, goal_rot, moving)

    def solve_goal_ik(self) -> None:
        """Solve q* for the staged state's goal from its measured q (kernels/goal_ik.py) into the guide target;
        optimize calls it when set_state saw a goal change. Plain launches (outside the solve's graph), about
        restarts x iterations damped least-squares steps: on the CPU some ms, once per goal."""
        self.goal_ik.solve()

    @property
    def goal_ik_solves(self) -> int:
        """How many times q* was solved."""
        return self.goal_ik.solves

    def set_world(self, rows: np.ndarray, rev: int = 0) -> None:
        """Stage the world of the next solve: packed rows (n <= W_MAX, 15) as a state carries them, already
        validated (shared.protocol.decode checks them; shared.world documents the layout). Fills :attr:`world`
        (host, float64) and the staging buffer's host views of :attr:`world_device` (the next solve copies them in
        with the state; on the CPU with fusion on they are the device's); nothing is written when the rows did not
        change."""
        self.staged.set_world(rows, rev)

    @property
    def world(self):
        """The world of the last set_world (shared.world.WorldArrays), float64 on the host."""
        return self.staged.world

    @property
    def world_updates(self) -> int:
        """set_world calls that changed the arrays."""
        return self.staged.world_updates

    def stages(self) -> list[Stage]:
        """The operations of the next solve in order, grouped as the paper's Table I (both lists built once, at
        construction: solver_side/stages.py). "collision" is there only with cost.collision.parallel on and
        obstacles in the staged world (set_world): with none, a solve does no collision work at all."""
        return list(self._solve_stages())

    def _with_collision(self) -> bool:
        """Whether the next solve runs the collision stage: parallel, and obstacles in the world set_world staged
        (the device's count is the same number: set_world writes it, the solve's copy-in stage copies it)."""
        return self.collision_parallel and self.world.count > 0

    def _solve_stages(self) -> tuple[Stage, ...]:
        return self._stages_collision if self._with_collision() else self._stages

    def _issue(self, stages: tuple[Stage, ...]) -> None:
        for stage in stages:
            stage.issue()

    def optimize(self) -> None:
        """One solve: copy in, horizon, sample, (trajectories), rollout + cost, reduce, update, copy out.

        With graphs on, the first solve runs as plain launches (it loads the kernels) and is then captured; every
        later solve is one replay of that graph. With the collision stage (cost.collision.parallel) there are two
        stage lists, with and without it, picked by the staged world's count, and so two graphs, both captured
        after the first solve (a capture only records: the first world with obstacles, later, is a replay too)."""
        if self.goal_ik.pending:
            self.solve_goal_ik()
        graph = self._graphs.get(self._with_collision())
        if graph is not None:
            wp.capture_launch(graph)
        else:
            self._issue(self._solve_stages())
            if self.uses_graph:
                lists = {False: self._stages, True: self._stages_collision} if self.collision_parallel else \
                    {False: self._stages}
                for key, stages in lists.items():
                    with wp.ScopedCapture(device=self.device) as capture:
                        self._issue(stages)
                    self._graphs[key] = capture.graph
        self.synchronize()

    @property
    def graphs(self) -> dict[bool, object]:
        """The captured graphs by whether they hold the collision stage (empty before the first solve, or with
        graphs off)."""
        return self._graphs

    def synchronize(self) -> None:
        if self.device != "cpu":
            wp.synchronize_device(self.device)

    def state_update_only(self) -> None:
        """The predicted trajectories written out for every sample and step, alone (the benchmark's Table I
        breakdown; the solve of single-instance sampling evaluates eq. 16 inside the cost kernel instead)."""
        self.trajectory_stage().issue()

    def trajectory_stage(self) -> Stage:
        """The sampling method's trajectories written out on their own (``methods.SamplingMethod.trajectory_alone``;
        for single-instance sampling a stage the solve does not run, its buffers allocated on first use)."""
        self.buffers.trajectories()
        return self.sampling_method.trajectory_alone(self.buffers)

    def action(self) -> PlanResult:
        """The result of the last :meth:`optimize`."""
        r, d = self._result_view, self.dof
        return PlanResult(
            ddq=r[:d].astype(np.float64),  # the one conversion out
            e_cur=float(r[d + RESULT_E_CUR]),
            dt2_s=float(r[d + RESULT_DT2]),
            horizon_s=float(r[d + RESULT_HORIZON]),
            min_cost=float(r[d + RESULT_MIN_COST]),
            finite=bool(r[d + RESULT_FINITE] > 0.5),
            ess=float(r[d + RESULT_ESS]),
            temperature=float(r[d + RESULT_LAMBDA]),
        )

    @property
    def fine_step_s(self) -> float:
        """dt1 the solves use now (mppi.dt1_s, or what :meth:`set_fine_step` set)."""
        return float(self.buffers.horizon_params.dt1)

    def set_fine_step(self, dt1_s: float) -> None:
        """Plan from the next solve on with fine steps of ``dt1_s`` (the server's mppi.slow_step_factor): eq. 16's and
        eq. 27's dt1 and the sampling's shortest and longest horizons, exactly as a planner built with mppi.dt1_s
        = dt1_s has them (tested); captured graphs hold the old values, so they are captured again."""
        m, h = self.cfg.mppi, self.cfg.horizon
        if not 0.0 < dt1_s <= 1.0:
            raise ConfigError("mppi.slow_step_factor", dt1_s, "a fine step in (0, 1] s")
        if dt1_s == self.fine_step_s:
            return
        self.buffers.horizon_params.dt1 = dt1_s
        self.buffers.sample_params.t_min = m.steps * dt1_s
        self.buffers.sample_params.t_max = m.fine_steps * dt1_s + (m.steps - m.fine_steps) * h.dt2_max_s
        self._graphs.clear()

    def solve(self, q, dq, goal_pos, goal_rot, goal_vel=None) -> PlanResult:
        """set_state + optimize + action."""
        self.set_state(q, dq, goal_pos, goal_rot, goal_vel)
        self.optimize()
        return self.action()

    # -- diagnostics (copies; not for the hot path) -----------------------------------------------------------------

    @property
    def warm_start(self) -> np.ndarray:
        """The warm start of the next solve, (M,) = (control_steps * dof,) flattened by step."""
        return self.buffers.u.numpy().astype(np.float64)

    def last_u_star(self) -> np.ndarray:
        """Eq. 25's u* of the last solve, (M,); for conventional MPPI the warm start is it shifted by a step."""
        return self.buffers.u_star.numpy().astype(np.float64)

    def set_warm_start(self, u: np.ndarray) -> None:
        self.buffers.u.assign(np.asarray(u, dtype=self._np_scalar))

    def last_samples(self) -> np.ndarray:
        """du of the last solve, (N, M)."""
        return self.buffers.du.numpy().astype(np.float64)

    def last_costs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(S_n, S~_n, per-term totals (N, T), normalised weights) of the last solve."""
        b = self.buffers
        return tuple(a.numpy().astype(np.float64) for a in (b.costs, b.compensated, b.term_totals, b.weights))

    def goal_target(self) -> GoalTarget | None:
        """The goal-time target q* and how it was chosen (mppi.goal_ik.mode; None when off)."""
        return self.goal_ik.target()

    def goal_ik_restarts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every restart of the last q* solve: configurations (R, dof), errors (R, 2) [m, rad], scores (R,)."""
        return self.goal_ik.restarts()

    def term_breakdown(self) -> dict[str, dict[str, float]]:
        """Per-term cost totals of the last solve: of the lowest-cost sample and averaged with the weights of
        eq. 25 (the split of what drove u*). Keys: the table of terms' names (shared/cost_terms.py)."""
        _, compensated, terms, weights = self.last_costs()
        best = int(np.argmin(compensated))
        mean = weights @ terms
        return {"best": {n: float(terms[best, i]) for i, n in enumerate(TERM_NAMES)},
                "weighted": {n: float(mean[i]) for i, n in enumerate(TERM_NAMES)},
                "best_sample": best, "effective_samples": float(1.0 / max(1e-300, float(weights @ weights)))}

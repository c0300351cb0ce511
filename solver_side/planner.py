"""The MPPI planner: allocate once, then set_state / optimize / action.

``mppi.method`` picks the sampling: the paper's single-instance sampling (Algorithm 2), or the baselines in the same
kernels and cost, conventional MPPI (Algorithm 1) and spline sampling; each is a module of solver_side/methods that
declares its control steps, its buffers and its own stages (state update, cost), put into the stage list once.

Everything that changes per solve (state, goal, dt2, warm start, the sampler's seed and counter) lives in device
arrays, so one solve is a fixed sequence of operations: on CUDA it is captured once into a graph and each solve is
one replay (a pinned host-to-device copy, the kernels, and with ``mppi.fusion = "off"`` a device-to-host copy);
nothing is allocated after the first solve. The CPU runs the same operations as plain launches (``mppi.graph``).
With ``cost.collision.parallel`` on (CUDA's default) there are two such sequences, with and without the
"collision" stage, and two graphs: a solve whose world holds no obstacle runs the one without.

``mppi.fusion`` picks the kernels of a solve (:meth:`Planner.stages`): "off", one kernel per stage of the paper's
Table I (horizon, sampling, rollout, reduce, update) and a copy each way; "on", horizon + sampling is one kernel,
the rollout reduces its own samples (eq. 18, 24), the update kernel writes the result straight into the host's
pinned buffer, and on the CPU the state buffer is the kernels' own (no copy in); "full", also the self-collision
network evaluated per predicted state instead of after a preactivation kernel; "auto", "on" on every device (on an
H100 the fused solve took 0.841-0.853 of the unfused one's p50 in float32: BENCHMARKS.md).

``mppi.precision`` picks the kernel set (float32 or float64, the same kernel source: solver_side.kernels) at
construction; every device array has that set's scalar type. The host side stays float64: the state is converted
once when staged into the host buffer, the result once when read (``action``), and the diagnostic copies return
float64 arrays.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import warp as wp

from shared.config import Config
from shared.cost_terms import TERM_NAMES
from shared.errors import ConfigError
from shared.link_spheres import ARMS as SPHERE_ARMS
from shared.link_spheres import JointSpheres, joint_frame_spheres, load_link_spheres, plant_spheres_path
from shared.arms.base import KinematicChain
from shared.self_collision import SelfCollisionNet, weights_path
from shared.stop_bound import StopBound, solver_bound
from shared.world import ROW, W_MAX, WorldArrays
from solver_side.kernels import kernel_set
from solver_side.kernels.layout import (RESULT_DT2, RESULT_E_CUR, RESULT_ESS, RESULT_FINITE, RESULT_HORIZON,
                                        RESULT_LAMBDA, RESULT_MIN_COST, goal_velocity_slice, result_size,
                                        state_size)
from solver_side.kernels.self_collision import MAX_DOF
from solver_side.methods import Stage, sampling_method
from solver_side.reference import goal_ik_seeds, self_distance_spheres, strided_weights
from solver_side.staging import Staging

SAMPLING_BLOCK = 256  # threads per block of the sampling kernels on CUDA
# Lanes per fused rollout block chosen from K at most: a CUDA block has 64 Ki registers, and the rollout holds about
# 100 per thread (93 measured in float32), so 512 lanes would be at the limit and 1024 beyond it.
MAX_ROLLOUT_LANES = 256
# Lanes per block of the collision stage (cost.collision.parallel): one warp. A lane takes obstacles lane, lane + 32,
# ..., so up to 32 obstacles each lane has at most one; 64 lanes would give that up to W_MAX, but a second warp per
# block halves the blocks an SM holds at the stage's registers (docs/collision.md, "The parallel stage")
COLLISION_LANES = 32


class WorldDevice(NamedTuple):
    """The world on the planner's device, for the collision kernel (shared.world, "fixed-size arrays"): W_MAX rows
    each, rows >= count zero; scalar = the kernel set's (float32 or float64). Views of the planner's staging buffer
    (solver_side/staging.py), allocated once, never moved (a captured graph keeps their addresses): ``set_world``
    writes the host's views, which the solve's "copy in" copies in with the state, one copy (on the CPU with fusion
    on the kernels read the host's views themselves).

    NB: ``quaternion`` is (w, x, y, z), the project's order, in a plain 4-vector: not a ``wp.quat`` (x, y, z, w)."""

    count: wp.array  # (1,) int32: active obstacles
    kind: wp.array  # (W_MAX,) int32: 0 sphere, 1 box, 2 capsule
    position: wp.array  # (W_MAX,) vec3 [m], base frame, at the state's time
    quaternion: wp.array  # (W_MAX,) vec4 (w, x, y, z)
    size: wp.array  # (W_MAX,) vec3 [m]: sphere (r, 0, 0), box (hx, hy, hz), capsule (r, half length, 0)
    velocity: wp.array  # (W_MAX,) vec3 [m/s]: position at horizon time t is p + v t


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


class GoalTarget(NamedTuple):
    """The goal-time joint target q* of the current goal (mppi.goal_ik) and how it was chosen."""

    q: np.ndarray  # (dof,) q* [rad]
    best: int  # the chosen restart
    converged: bool  # False: no restart converged free of collision; q* is the smallest-error restart
    pos_err_m: float  # q*'s final position error [m]
    rot_err_rad: float  # ... and rotation angle error [rad]
    score: float  # its score (0 for the fallback)
    path_hits: int  # network-colliding points on the straight joint line from the measured q to q*
    candidates: int  # restarts that converged and are free by the network
    solves: int  # how many times q* was solved in this planner's life


def resolve_device(name: str) -> str:
    """'auto' -> 'cuda:0' when a CUDA device exists, else 'cpu'; 'cuda' -> 'cuda:0'; others checked to exist."""
    wp.init()
    n_cuda = wp.get_cuda_device_count()
    if name == "auto":
        return "cuda:0" if n_cuda > 0 else "cpu"
    if name == "cuda":
        name = "cuda:0"
    if name == "cpu":
        return name
    index = int(name.split(":")[1])
    if index >= n_cuda:
        raise ConfigError("server.device", name, f"'cpu' or one of cuda:0..cuda:{n_cuda - 1}" if n_cuda
                          else "'cpu' or 'auto' (no CUDA device is present)")
    return name


def resolve_precision(name: str, device: str) -> str:
    """mppi.precision for a resolved device: 'auto' -> float32 on CUDA, float64 on the CPU (docs/configuration.md,
    says why); 'float32' and 'float64' as given."""
    if name == "auto":
        return "float64" if device == "cpu" else "float32"
    return name


class Planner:
    """Single-instance MPPI on one Warp device.

    Args:
        cfg: the configuration (sections mppi, horizon, cost).
        chain: the robot's kinematic chain (``FR3.kinematic_chain()``).
        device: a Warp device name ("cpu", "cuda:0", ...), already resolved.
        net: the self-collision network; by default :func:`arm_network` (``cost.self_collision.network``, or the
            arm's shipped file) when that term is enabled.
        spheres: the arm's link spheres for the obstacle collision cost, in their joints' frames; by default
            :func:`arm_spheres` (``cost.collision.spheres`` or the shipped plant-covering file).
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
        self.sampling_method = sampling_method(m.method)  # its control steps, buffers and stages (methods/)
        self.control_len = self.sampling_method.control_steps(m) * self.dof  # M accelerations sampled per rollout
        self.uses_graph = m.graph == "on" or (m.graph == "auto" and device != "cpu")
        # "auto" = "on" on every device: on an H100 the fused solve took 0.853 of the unfused one's p50 (float32),
        # "full" 1.147 (BENCHMARKS.md, GPU section); tests/test_fusion.py runs every fused kernel on both devices
        self.fused = m.fusion in ("on", "full", "auto")
        # blocks of horizon_sampling_kernel: one on a CPU without Warp's CPU blocks (its one lane computes the
        # horizon once and draws every offset), else enough for one offset per lane
        one_lane = device == "cpu" and not getattr(wp.config, "enable_cpu_blocks", False)
        offsets = m.samples * self.control_len
        self._sampling_blocks = 1 if one_lane else (offsets + SAMPLING_BLOCK - 1) // SAMPLING_BLOCK
        # the network's first layer per predicted state (no preactivation kernel): fusion "full" only
        self.per_state_net = m.fusion == "full"
        self.precision = resolve_precision(m.precision, device)
        self.kernels = ks = kernel_set(self.precision)  # every kernel and device type of the solve, one precision
        scalar = self._scalar = ks.dtypes.scalar  # the device arrays' type; the host side stays float64
        self._np_scalar = ks.dtypes.np_scalar
        self._block_dim = m.block_dim
        for name in ("sigma", "sigma_long", "control_cost"):
            if len(getattr(m, name)) != self.dof:
                raise ConfigError(f"mppi.{name}", getattr(m, name), f"{self.dof} values, one per joint")
        if self.dof > MAX_DOF:
            raise ConfigError("model", chain.dof, f"a chain of at most {MAX_DOF} joints")
        sc = cfg.cost.self_collision
        if sc.enabled and net is None:
            net = arm_network(cfg)
        if sc.enabled and net.w1.shape[0] != self.dof:
            raise ConfigError("cost.self_collision.enabled", True, f"false for a {self.dof}-joint chain (the "
                              f"network takes {net.w1.shape[0]} joint angles)")
        self.net = net if sc.enabled else None
        with wp.ScopedDevice(device):
            self._chain = ks.kinematics.make_chain(chain, device)
            self._cost_params = ks.costs.make_cost_params(cfg)
            self._net_params = ks.self_collision.make_net_params(self.net, self.dof, device)
            hidden = self._net_params.b1.shape[0]
            self._net_shared = wp.zeros((2, hidden), dtype=scalar)
            self._net_per_sample = wp.zeros((self.samples, hidden), dtype=scalar)
            # eq. 29's dtheta_goal (cost.damping.about_goal): written by the horizon kernels, read by the cost's
            self._horizon_params = ks.horizon.make_horizon_params(cfg, self._cost_params.damping_ref)
            self._update_params = ks.update.UpdateParams()
            self._update_params.temperature = m.temperature if m.temperature_mode == "fixed" else \
                m.temperature_relative
            self._update_params.relative = int(m.temperature_mode == "relative")
            self._update_params.exploration = m.exploration
            self._update_params.ddq_max = m.ddq_max
            self._update_params.in_place = int(not self.sampling_method.shift_warm_start)
            self._sigma = wp.array(np.asarray(m.sigma), dtype=scalar)
            self._sigma_long = wp.array(np.asarray(m.sigma_long), dtype=scalar)
            self._sample_params = ks.sampling.make_sample_params(cfg)
            self._informed = m.informed == "on"
            self._informed_params = ks.informed.make_informed_params(cfg)
            # the robot's stop bound, stricter (mppi.stop_bound, kernels/stop_bound.py): None = the paper's samples
            self.stop_bound = arm_stop_bound(cfg) if m.stop_bound else None
            if self.stop_bound is not None and len(self.stop_bound.upper) != self.dof:
                raise ConfigError("mppi.stop_bound", True, f"false for a {self.dof}-joint chain (model.robot = "
                                  f"{cfg.model.robot!r} has {len(self.stop_bound.upper)} joints)")
            self._stop_bound_params = ks.stop_bound.make_stop_bound_params(self.stop_bound, device)
            self._guide = wp.zeros(self.dof, dtype=scalar)  # the informed IK target (kernels/informed.py)
            self._informed_fractions = wp.array(np.asarray(m.informed_fractions), dtype=scalar)
            # the goal-time joint target q* (mppi.goal_ik, kernels/goal_ik.py): solved into _guide per goal
            self._goal_ik = m.goal_ik == "on"
            self._goal_ik_params = ks.goal_ik.make_goal_ik_params(cfg)
            restarts = m.goal_ik_restarts if self._goal_ik else 1
            self._goal_ik_seeds = wp.array(goal_ik_seeds(chain, cfg) if self._goal_ik else np.zeros((1, self.dof)),
                                           dtype=scalar)
            self._goal_ik_q = wp.zeros((restarts, self.dof), dtype=scalar)
            self._goal_ik_err = wp.zeros((restarts, 2), dtype=scalar)
            self._goal_ik_scores = wp.zeros(restarts, dtype=scalar)
            self._goal_ik_hits = wp.zeros(restarts, dtype=wp.int32)
            self._goal_ik_info = wp.zeros(ks.goal_ik.INFO_SIZE, dtype=scalar)
            self._control_cost = wp.array(np.asarray(m.control_cost), dtype=scalar)
            self._seed = wp.array(np.array([m.seed, 0], dtype=np.int32), dtype=wp.int32)
            self._result = wp.zeros(result_size(self.dof), dtype=scalar)
            self._u = wp.zeros(self.control_len, dtype=scalar)  # warm start of the next solve
            self._u_star = wp.zeros(self.control_len, dtype=scalar)  # eq. 25's u* of the last solve
            self._du = wp.zeros((self.samples, self.control_len), dtype=scalar)
            self._theta = self._dtheta = None  # (N, K, dof) predicted trajectories, where a method writes them
            for name, shape in self.sampling_method.buffers(self.samples, self.steps, self.dof).items():
                setattr(self, f"_{name}", wp.zeros(shape, dtype=scalar))
            self._step_time = wp.zeros(self.steps, dtype=scalar)
            self._terms = wp.zeros((self.samples, self.steps, ks.costs.N_TERMS), dtype=scalar)
            self._term_totals = wp.zeros((self.samples, ks.costs.N_TERMS), dtype=scalar)
            self._costs = wp.zeros(self.samples, dtype=scalar)
            self._compensated = wp.zeros(self.samples, dtype=scalar)
            self._weights = wp.zeros(self.samples, dtype=scalar)
            # the measured state and the world: one staging buffer, one copy in (solver_side/staging.py); on the
            # CPU with fusion on the kernels read the host's views themselves (no copy in)
            vec3, vec4 = ks.dtypes.vec3, (wp.vec4f if self.precision == "float32" else wp.vec4d)
            self._staging = Staging({"state": (scalar, (state_size(self.dof),)), "count": (wp.int32, (1,)),
                                     "kind": (wp.int32, (W_MAX,)), "position": (vec3, (W_MAX,)),
                                     "quaternion": (vec4, (W_MAX,)), "size": (vec3, (W_MAX,)),
                                     "velocity": (vec3, (W_MAX,))},
                                    device, separate=not (self.fused and device == "cpu"), pinned=device != "cpu")
            self._state = self._staging.device["state"]
            self.world_device = WorldDevice(*(self._staging.device[f] for f in WorldDevice._fields))
            # the obstacle collision cost: the arm's spheres and references to the world and the step times
            self.joint_spheres = js = arm_spheres(cfg) if spheres is None else spheres  # (the reference's form)
            self.spheres = ks.collision.ArmSpheres(js, chain) if js is not None else None
            # cost.collision.parallel: the term in its own stage over the evaluated steps (those with a stride
            # weight, the stage's rows), a lane per obstacle; "auto" = on CUDA only (docs/collision.md)
            par = cfg.cost.collision.parallel
            evaluated = np.flatnonzero(strided_weights(cfg) > 0)
            # the self-distance term (cost.self_distance; not in the paper): the robot's guard's spheres and pairs
            self.self_spheres = sd = self_distance_spheres(cfg)  # (the reference's form)
            if sd is not None and int(sd.frame.max()) > self.dof:
                raise ConfigError("cost.self_distance.enabled", True, f"false for a {self.dof}-joint chain (the "
                                  f"{cfg.model.robot} spheres ride on joints up to {int(sd.frame.max())})")
            self._collision = ks.collision.make_collision_params(
                cfg, self.spheres, self.world_device, self._step_time, device,
                parallel=par == "on" or (par == "auto" and device != "cpu"), samples=self.samples,
                evaluated=evaluated, self_spheres=ks.self_distance.SelfPairs(*sd, chain) if sd is not None else None)
        self.collision_parallel = bool(self._collision.parallel)  # False also when the term is off or has no spheres
        self.collision_steps = len(evaluated)  # K_eval: the stage's rows per sample
        self.collision_lanes = COLLISION_LANES
        if self.collision_parallel:  # built and loaded now, not when the first obstacle comes (or inside a capture)
            wp.load_module(ks.collision_stage, device=device, block_dim=self.collision_lanes)
        # What set_state and set_world write: the staging buffer's host views (copied in by the solve's first
        # stage, so a captured graph carries them; on the CPU with fusion on, the kernels' own); numpy views of them
        self._world_views = WorldDevice(*(self._staging.host[f].numpy() for f in WorldDevice._fields))
        self.world = WorldArrays.empty()  # the world of the last set_world, float64 on the host
        self._world_rows = np.zeros((0, ROW))  # what the arrays hold (to skip unchanged worlds)
        self.world_updates = 0  # set_world calls that changed the arrays
        # a CUDA kernel writes pinned host memory directly (update_host_kernel)
        self._result_host = wp.zeros(result_size(self.dof), dtype=scalar, device="cpu", pinned=device != "cpu")
        # fused: the update kernel writes the host's buffer itself where the device can reach it (pinned memory on a
        # CUDA device with unified addressing, which Warp checks); otherwise the result is copied out as unfused
        self._result_direct = self.fused and wp.can_access(device, self._result_host)
        self._state_view = self._staging.host["state"].numpy()
        self._result_view = self._result_host.numpy()
        self._ik_goal: tuple[np.ndarray, np.ndarray] | None = None  # the goal q* was solved for (mppi.goal_ik)
        self._ik_pending = False  # a goal change seen by set_state, solved at the next optimize
        self.goal_ik_solves = 0  # how many times q* was solved
        # what every solve issues, in order (stages): without and, where the collision stage exists, with it; a solve
        # picks by the staged world's count (set_world), and with graphs on each list is its own captured graph
        self._stages = self._build_stages(False)
        self._stages_collision = self._build_stages(True) if self.collision_parallel else self._stages
        self._graphs: dict[bool, object] = {}

    # -- the planner interface -------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the warm start (u*_prev = 0) and rewind the sample stream to the configured seed's start, so
        that a new session draws the same samples whatever ran before it (e.g. the start-up warm-up solve)."""
        self._u.zero_()
        self._seed.assign(np.array([self.cfg.mppi.seed, 0], dtype=np.int32))
        self._ik_goal = None  # a new session solves q* again from its own first state (mppi.goal_ik)

    def set_state(self, q: np.ndarray, dq: np.ndarray, goal_pos: np.ndarray, goal_rot: np.ndarray,
                  goal_vel: np.ndarray | None = None) -> None:
        """Stage the measured state and the goal (position [m], rotation matrix) for the next solve; ``goal_vel``
        (6: linear [m/s], angular [rad/s], base frame; None: at rest) is the velocity of a moving goal, along which
        the cost takes each prediction step's goal (cost.tracking.lookahead_s)."""
        d = self.dof
        v = self._state_view  # of the kernels' scalar type: these assignments are the one conversion in
        v[:d] = q
        v[d:2 * d] = dq
        v[2 * d:2 * d + 3] = goal_pos
        v[2 * d + 3:2 * d + 12] = np.asarray(goal_rot).reshape(9)
        vel = goal_velocity_slice(d)
        v[vel] = 0.0 if goal_vel is None else goal_vel
        # a moving goal (as the kernels see it after the cast: layout.goal_moving) gets no q*, and the kernels
        # leave its guide and informed rows out, unless mppi.moving_goal_guide
        moving = bool(np.any(v[vel] != 0.0))
        if self._goal_ik and (not moving or self.cfg.mppi.moving_goal_guide) and self._goal_changed(goal_pos,
                                                                                                    goal_rot):
            self._ik_goal = (np.array(goal_pos, dtype=np.float64), np.array(goal_rot, dtype=np.float64))
            self._ik_pending = True

    def _goal_changed(self, goal_pos, goal_rot) -> bool:
        """A new goal for q* (mppi.goal_ik): none solved yet, or moved by more than goal_ik_replan_m / turned by
        more than goal_ik_replan_rad since."""
        if self._ik_goal is None:
            return True
        pos, rot = self._ik_goal
        goal_pos, goal_rot = np.asarray(goal_pos, dtype=np.float64), np.asarray(goal_rot, dtype=np.float64)
        if np.array_equal(pos, goal_pos) and np.array_equal(rot, goal_rot):
            return False
        m = self.cfg.mppi
        cos = np.clip(0.5 * (np.trace(rot.T @ goal_rot) - 1.0), -1.0, 1.0)
        return bool(np.linalg.norm(goal_pos - pos) > m.goal_ik_replan_m or np.arccos(cos) > m.goal_ik_replan_rad)

    def solve_goal_ik(self) -> None:
        """Solve q* for the staged state's goal from its measured q (kernels/goal_ik.py) into the guide target;
        optimize calls it when set_state saw a goal change. Plain launches (outside the solve's graph), about
        restarts x iterations damped least-squares steps: on the CPU some ms, once per goal."""
        ks, dev = self.kernels, self.device
        self._staging.copy_in()  # (nothing fused on the CPU: the kernels read the staged state itself)
        wp.launch(ks.goal_ik.goal_ik_kernel, dim=self._goal_ik_q.shape[0],
                  inputs=[self._chain, self._goal_ik_params, self._net_params, self._state, self._goal_ik_seeds,
                          self._goal_ik_q, self._goal_ik_err, self._goal_ik_scores, self._goal_ik_hits], device=dev)
        wp.launch(ks.goal_ik.goal_ik_select_kernel, dim=1,
                  inputs=[self._chain, self._goal_ik_q, self._goal_ik_err, self._goal_ik_scores, self._goal_ik_hits,
                          self._guide, self._goal_ik_info], device=dev)
        self._ik_pending = False
        self.goal_ik_solves += 1

    def set_world(self, rows: np.ndarray, rev: int = 0) -> None:
        """Stage the world of the next solve: packed rows (n <= W_MAX, 15) as a state carries them, already
        validated (shared.protocol.decode checks them; shared.world documents the layout). Fills :attr:`world`
        (host, float64) and the staging buffer's host views of :attr:`world_device` (the next solve copies them in
        with the state; on the CPU with fusion on they are the device's); nothing is written when the rows did not
        change."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.shape == self._world_rows.shape and np.array_equal(rows, self._world_rows):
            self.world = self.world._replace(rev=int(rev))
            return
        self.world = w = self.world.filled(rows, rev)
        v = self._world_views  # of the kernels' scalar type: these assignments convert
        v.count[0] = w.count
        v.kind[:] = w.kind
        v.position[:] = w.position
        v.quaternion[:] = w.quaternion
        v.size[:] = w.size
        v.velocity[:] = w.velocity
        self._world_rows = rows.copy()
        self.world_updates += 1

    def stages(self) -> list[Stage]:
        """The operations of the next solve in order, grouped as the paper's Table I (both lists built once, at
        construction).

        mppi.fusion "off": copy in, horizon, sampling, (state update), (collision), cost, update, copy out; the
        sampling stage also runs the informed rows and the stop bound's projection (mppi.stop_bound). Fused:
        (copy in, on CUDA), "horizon + sampling", (state update), (collision), cost (its kernels also reduce each
        sample: eq. 18, 24), update (which writes the host's result buffer). The state update, the collision stage
        and the cost are the sampling method's (solver_side/methods). "collision" is there only with
        cost.collision.parallel on and obstacles in the staged world (set_world): with none, a solve does no
        collision work at all."""
        return list(self._solve_stages())

    def _with_collision(self) -> bool:
        """Whether the next solve runs the collision stage: parallel, and obstacles in the world set_world staged
        (the device's count is the same number: set_world writes it, the solve's copy-in stage copies it)."""
        return self.collision_parallel and self.world.count > 0

    def _solve_stages(self) -> tuple[Stage, ...]:
        return self._stages_collision if self._with_collision() else self._stages

    def _build_stages(self, collision: bool) -> tuple[Stage, ...]:
        dev, n, ks = self.device, self.samples, self.kernels
        informed = (ks.informed.informed_kernel.key,) if self._informed else ()
        shift = (ks.rollout.shift_warm_start_kernel.key,) if self.sampling_method.shift_warm_start else ()
        bounded = (ks.stop_bound.stop_bound_kernel.key,) if self.stop_bound is not None else ()
        stages = []
        if self.fused:
            if self._staging.separate:
                stages.append(Stage("copy in", self._copy_in, ()))

            def horizon_sampling():  # eq. 26-27 on the measured state, the step times, and the samples
                blocks = self._sampling_blocks
                wp.launch_tiled(ks.sampling.horizon_sampling_kernel, dim=[blocks],
                                inputs=[self._chain, self._horizon_params, self._state, self._seed, self._sigma,
                                        self._sigma_long, self._sample_params, blocks, self._step_time, self._result,
                                        self._du], block_dim=SAMPLING_BLOCK, device=dev)
                self._informed_samples()
                self._bound_samples()

            stages.append(Stage("horizon + sampling", horizon_sampling,
                                (ks.sampling.horizon_sampling_kernel.key, *informed, *bounded)))
        else:
            def horizon():  # eq. 26-27 on the measured state, and the step times
                wp.launch(ks.horizon.horizon_kernel, dim=1,
                          inputs=[self._chain, self._horizon_params, self._state, self._step_time, self._result],
                          device=dev, block_dim=256)

            def sampling():
                wp.launch(ks.sampling.sample_offsets, dim=(n, self.control_len),
                          inputs=[self._seed, self._sigma, self._sigma_long, self._sample_params, self._result,
                                  self._du], device=dev, block_dim=256)
                self._informed_samples()
                self._bound_samples()

            stages += [Stage("copy in", self._copy_in, ()), Stage("horizon", horizon, (ks.horizon.horizon_kernel.key,)),
                       Stage("sampling", sampling, (ks.sampling.sample_offsets.key, *informed, *bounded))]
        state_update = self.sampling_method.state_update(self)
        if state_update is not None:
            stages.append(state_update)
        if collision:  # after the state update: the trajectory methods' stage reads their trajectories
            stages.append(self.sampling_method.collision(self))
        stages.append(self.sampling_method.cost(self))
        if self.fused:
            def update():  # eq. 25, the next warm start, and the result into the host's buffer
                wp.launch_tiled(ks.update.update_host_kernel, dim=[self.control_len],
                                inputs=[self._compensated, self._du, self._update_params, self._u, self._u_star,
                                        self._weights, self._result, self._seed,
                                        self._result_host if self._result_direct else self._result],
                                block_dim=self._block_dim, device=dev)
                self._shift_warm_start()

            stages.append(Stage("update", update, (ks.update.update_host_kernel.key, *shift)))
        else:
            def update():  # eq. 25, and the next warm start
                wp.launch_tiled(ks.update.update_kernel, dim=[self.control_len],
                                inputs=[self._compensated, self._du, self._update_params, self._u, self._u_star,
                                        self._weights, self._result, self._seed], block_dim=self._block_dim,
                                device=dev)
                self._shift_warm_start()

            stages.append(Stage("update", update, (ks.update.update_kernel.key, *shift)))
        if not self._result_direct:  # (never with fusion off)
            stages.append(Stage("copy out", self._copy_out, ()))
        return tuple(stages)

    def _rollout_lanes(self) -> int:
        """Lanes of a fused rollout + reduction block (one sample): one per step, as a power of two, at least
        mppi.rollout_block_dim; at most MAX_ROLLOUT_LANES unless rollout_block_dim asks for more (beyond, the lanes
        stride over the steps)."""
        per_step = min(MAX_ROLLOUT_LANES, 1 << max(0, self.steps - 1).bit_length())
        return max(self.cfg.mppi.rollout_block_dim, per_step)

    def _copy_in(self) -> None:
        """The staged state and world, one copy (solver_side/staging.py)."""
        self._staging.copy_in()

    def _copy_out(self) -> None:
        wp.copy(self._result_host, self._result)

    def _informed_samples(self) -> None:
        if self._informed:  # rows 1.. of du: braking and landing accelerations (kernels/informed.py)
            wp.launch(self.kernels.informed.informed_kernel, dim=1,
                      inputs=[self._chain, self._informed_params, self._state, self._u, self._result,
                              self._informed_fractions, self._du, self._guide], device=self.device)

    def _bound_samples(self) -> None:
        if self.stop_bound is not None:  # every sample's first acceleration into the stop bound (kernels/stop_bound.py)
            wp.launch(self.kernels.stop_bound.stop_bound_kernel, dim=(self.samples, self.dof),
                      inputs=[self._stop_bound_params, self._state, self._u, self._du], device=self.device,
                      block_dim=256)

    def _preactivation(self) -> None:
        """The network's first layer along single-instance rollouts (self_collision.rollout_preactivation_kernel)."""
        wp.launch(self.kernels.self_collision.rollout_preactivation_kernel,
                  dim=(self.samples, self._net_per_sample.shape[1]),
                  inputs=[self._net_params, self._state, self._u, self._du, self._net_shared, self._net_per_sample],
                  device=self.device, block_dim=256)

    def _reduce(self) -> None:
        """Unfused: S_n (eq. 18) and S~_n (eq. 24) of every sample from the stored per-step terms."""
        wp.launch_tiled(self.kernels.update.reduce_kernel, dim=[self.samples],
                        inputs=[self._terms, self._u, self._du, self._control_cost, self._update_params,
                                self._term_totals, self._costs, self._compensated],
                        block_dim=self._block_dim, device=self.device)

    def _shift_warm_start(self) -> None:
        if self.sampling_method.shift_warm_start:  # Algorithm 1's warm start: u*, shifted by one control step
            wp.launch(self.kernels.rollout.shift_warm_start_kernel, dim=self.control_len,
                      inputs=[self._u_star, self._u, self.dof], device=self.device, block_dim=256)

    def _issue(self, stages: tuple[Stage, ...]) -> None:
        for stage in stages:
            stage.issue()

    def optimize(self) -> None:
        """One solve: copy in, horizon, sample, (trajectories), rollout + cost, reduce, update, copy out.

        With graphs on, the first solve runs as plain launches (it loads the kernels) and is then captured; every
        later solve is one replay of that graph. With the collision stage (cost.collision.parallel) there are two
        stage lists, with and without it, picked by the staged world's count, and so two graphs, both captured
        after the first solve (a capture only records: the first world with obstacles, later, is a replay too)."""
        if self._ik_pending:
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
    def _graph(self):
        """The captured graph of a solve without the collision stage (None before the first such solve)."""
        return self._graphs.get(False)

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
        with wp.ScopedDevice(self.device):
            if self._theta is None:
                self._theta = wp.zeros((self.samples, self.steps, self.dof), dtype=self._scalar)
                self._dtheta = wp.zeros((self.samples, self.steps, self.dof), dtype=self._scalar)
        return self.sampling_method.trajectory_alone(self)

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
        return float(self._horizon_params.dt1)

    def set_fine_step(self, dt1_s: float) -> None:
        """Plan from the next solve on with fine steps of ``dt1_s`` (the server's mppi.slow_step_factor): eq. 16's and
        eq. 27's dt1 and the sampling's shortest and longest horizons, exactly as a planner built with mppi.dt1_s
        = dt1_s has them (tested); captured graphs hold the old values, so they are captured again."""
        m, h = self.cfg.mppi, self.cfg.horizon
        if not 0.0 < dt1_s <= 1.0:
            raise ConfigError("mppi.slow_step_factor", dt1_s, "a fine step in (0, 1] s")
        if dt1_s == self.fine_step_s:
            return
        self._horizon_params.dt1 = dt1_s
        self._sample_params.t_min = m.steps * dt1_s
        self._sample_params.t_max = m.fine_steps * dt1_s + (m.steps - m.fine_steps) * h.dt2_max_s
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
        return self._u.numpy().astype(np.float64)

    def last_u_star(self) -> np.ndarray:
        """Eq. 25's u* of the last solve, (M,); for conventional MPPI the warm start is it shifted by a step."""
        return self._u_star.numpy().astype(np.float64)

    def set_warm_start(self, u: np.ndarray) -> None:
        self._u.assign(np.asarray(u, dtype=self._np_scalar))

    def last_samples(self) -> np.ndarray:
        """du of the last solve, (N, M)."""
        return self._du.numpy().astype(np.float64)

    def last_costs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(S_n, S~_n, per-term totals (N, T), normalised weights) of the last solve."""
        return tuple(a.numpy().astype(np.float64) for a in (self._costs, self._compensated, self._term_totals,
                                                            self._weights))

    def goal_target(self) -> GoalTarget | None:
        """The goal-time target q* and how it was chosen (mppi.goal_ik; None when off)."""
        if not self._goal_ik:
            return None
        gi = self.kernels.goal_ik
        info = self._goal_ik_info.numpy().astype(np.float64)
        return GoalTarget(q=self._guide.numpy().astype(np.float64), best=int(info[gi.INFO_BEST]),
                          converged=bool(info[gi.INFO_CONVERGED] > 0.5), pos_err_m=float(info[gi.INFO_POS_ERR]),
                          rot_err_rad=float(info[gi.INFO_ROT_ERR]), score=float(info[gi.INFO_SCORE]),
                          path_hits=int(info[gi.INFO_PATH_HITS]), candidates=int(info[gi.INFO_CANDIDATES]),
                          solves=self.goal_ik_solves)

    def goal_ik_restarts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every restart of the last q* solve: configurations (R, dof), errors (R, 2) [m, rad], scores (R,)."""
        return tuple(a.numpy().astype(np.float64) for a in (self._goal_ik_q, self._goal_ik_err,
                                                            self._goal_ik_scores))

    def term_breakdown(self) -> dict[str, dict[str, float]]:
        """Per-term cost totals of the last solve: of the lowest-cost sample and averaged with the weights of
        eq. 25 (the split of what drove u*). Keys: the table of terms' names (shared/cost_terms.py)."""
        _, compensated, terms, weights = self.last_costs()
        best = int(np.argmin(compensated))
        mean = weights @ terms
        return {"best": {n: float(terms[best, i]) for i, n in enumerate(TERM_NAMES)},
                "weighted": {n: float(mean[i]) for i, n in enumerate(TERM_NAMES)},
                "best_sample": best, "effective_samples": float(1.0 / max(1e-300, float(weights @ weights)))}


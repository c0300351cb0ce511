"""[mppi] and [horizon]: the solver's sampling, eq. 25's update and the dynamic horizon (read by the solver side)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from shared.config.checks import (AUTO_OFF_ON, NJ, _check_bool, _check_choice, _check_number, _check_vector)
from shared.errors import ConfigError

SAMPLING_METHODS = ("single_instance", "conventional", "spline")
PRECISIONS = ("auto", "float32", "float64")  # mppi.kernels.precision; "auto" is resolved per device by the solver
FUSIONS = ("auto", "off", "on", "full")  # mppi.kernels.fusion; "auto" is resolved per device by the solver
SPLINE_KNOTS = 2  # knots per rollout of mppi.method = "spline" (paper section IV-C, after ref. [45])
_INFORMED = ("fractions", "damping", "iterations", "limit_margin_rad", "guide_w", "guide_fade")
_GOAL_IK = ("restarts", "iterations", "damping", "max_step_rad", "limit_margin_rad", "tol_m", "tol_rad", "w_margin",
            "margin_ref_rad", "w_mani", "mani_ref", "w_path", "path_points", "seed", "replan_m", "replan_rad")
_KERNELS = ("graph", "precision", "fusion", "block_dim", "rollout_block_dim")
# The [mppi] keys that moved into its sub-tables: old key -> new key under mppi. (the loader refuses the old ones,
# naming the new; harness.experiments.runner reads results recorded under the old ones)
MOVED_KEYS: dict[str, str] = {
    "informed": "informed.mode", "goal_ik": "goal_ik.mode", "moving_goal_guide": "goal_ik.moving_goal_guide",
    **{f"informed_{n}": f"informed.{n}" for n in _INFORMED}, **{f"goal_ik_{n}": f"goal_ik.{n}" for n in _GOAL_IK},
    **{n: f"kernels.{n}" for n in _KERNELS}}


@dataclass(frozen=True)
class InformedConfig:
    """[mppi.informed]: the informed samples (solver_side/kernels/informed.py; not in the paper)."""

    # Informed samples (solver_side/kernels/informed.py; not in the paper): "on" overwrites rollout 1 with a braking
    # acceleration (-dq / t_K) and rollouts 2.. with a damped-least-squares landing on the goal at each fraction of
    # the horizon t_K in mppi.informed.fractions; eq. 25 weighs them by their predicted cost like any sample.
    # single_instance only. "auto" (default): "on" for single_instance with enough samples (see MPPIConfig's check),
    # "off" otherwise; "off" keeps the paper's purely random samples.
    mode: str = "auto"
    fractions: tuple[float, ...] = (0.5, 1.0, 2.0)
    damping: float = 0.05  # mu of J^T (J J^T + mu^2 I)^-1 [-]
    iterations: int = 8  # damped least-squares IK steps toward the landing target
    limit_margin_rad: float = 0.1  # the landing target stays this far inside the joint limits
    # With mppi.informed.mode "on" and this > 0, the tracking term of every rollout step also holds
    # mppi.informed.guide_w * |theta - q_IK|^2 [1/rad^2], q_IK the landing's IK target: a joint-space pull that
    # carries the arm through reconfigurations the task-space cost alone holds back (0: off). 100: BENCHMARKS.md,
    # random goals (setting B).
    guide_w: float = 100.0
    # The guide's weight fades with eq. 26's e_cur on the measured state: w_guide * e^2 / (e^2 + fade^2), so the
    # final approach is the paper's task-space cost alone (0: no fade, the full weight at every e_cur). The guide has
    # its own term in the per-term accounting ("guide", Planner.term_breakdown).
    guide_fade: float = 0.05

    def __post_init__(self) -> None:
        s = "mppi.informed"
        _check_choice(s, "mode", self.mode, AUTO_OFF_ON)
        object.__setattr__(self, "fractions", _check_vector(s, "fractions", self.fractions, None, lo=0.0,
                                                            lo_open=True))
        _check_number(s, "damping", self.damping, 0.0, lo_open=True)
        _check_number(s, "iterations", self.iterations, 1, 1000, integer=True)
        _check_number(s, "limit_margin_rad", self.limit_margin_rad, 0.0)
        _check_number(s, "guide_w", self.guide_w, 0.0)
        _check_number(s, "guide_fade", self.guide_fade, 0.0)


@dataclass(frozen=True)
class GoalIKConfig:
    """[mppi.goal_ik]: the goal-time joint target q* (solver_side/kernels/goal_ik.py; not in the paper)."""

    # The goal-time joint target q* (solver_side/kernels/goal_ik.py; not in the paper): "on" solves a multi-start
    # damped least-squares IK once per goal (mppi.goal_ik.restarts threads: the measured q and fixed configurations
    # drawn inside the limits from mppi.goal_ik.seed), picks q* by the score documented there (joint-space distance
    # at dq_max, limit margin, manipulability, a straight joint line free by the self-collision network), and
    # keeps it until the goal moves by more than mppi.goal_ik.replan_m / mppi.goal_ik.replan_rad. The informed samples
    # (mppi.informed.mode = "on") then land on q* and the guide term (mppi.informed.guide_w, mppi.informed.guide_fade)
    # pulls toward it. single_instance only; "auto" (default) resolves as mppi.informed.mode's "auto" does.
    mode: str = "auto"
    # A moving goal (the state's goal_vel not zero: a streamed reference): false (default) solves no q* for it and
    # turns the guide term and the informed samples off on those solves (rows 1.. stay random samples); a tracked
    # reference needs no reconfiguration, and a q* re-solved every mppi.goal_ik.replan_m pulls the arm off the path
    # (docs/results.md, Fig. 10). true: as for a goal at rest. The goal at rest again (goal_vel zero) gets its q*.
    moving_goal_guide: bool = False
    restarts: int = 128
    iterations: int = 100
    damping: float = 0.05  # mu [-]
    max_step_rad: float = 0.2  # largest joint entry of one IK step
    limit_margin_rad: float = 0.1  # the IK iterates (and q*) stay this far inside the limits
    tol_m: float = 1e-4  # a restart converged: final position error below this ...
    tol_rad: float = 1e-3  # ... and rotation angle below this
    w_margin: float = 1.0  # score: weight of the limit-margin shortfall, reference margin [rad]
    margin_ref_rad: float = 0.3
    w_mani: float = 1.0  # score: weight of the manipulability shortfall below mppi.goal_ik.mani_ref
    mani_ref: float = 0.05
    w_path: float = 10.0  # score: weight of the colliding fraction of the straight joint line
    path_points: int = 16
    seed: int = 0  # of the restarts' fixed start configurations
    replan_m: float = 0.001  # a goal change: the goal moved more than this [m] ...
    replan_rad: float = 0.01  # ... or turned more than this [rad] since q* was solved

    def __post_init__(self) -> None:
        s = "mppi.goal_ik"
        _check_choice(s, "mode", self.mode, AUTO_OFF_ON)
        _check_bool(s, "moving_goal_guide", self.moving_goal_guide)
        _check_number(s, "restarts", self.restarts, 1, 4096, integer=True)
        _check_number(s, "iterations", self.iterations, 1, 10000, integer=True)
        _check_number(s, "damping", self.damping, 0.0, lo_open=True)
        _check_number(s, "max_step_rad", self.max_step_rad, 0.0, lo_open=True)
        _check_number(s, "limit_margin_rad", self.limit_margin_rad, 0.0)
        _check_number(s, "tol_m", self.tol_m, 0.0, lo_open=True)
        _check_number(s, "tol_rad", self.tol_rad, 0.0, lo_open=True)
        _check_number(s, "w_margin", self.w_margin, 0.0)
        _check_number(s, "margin_ref_rad", self.margin_ref_rad, 0.0, lo_open=True)
        _check_number(s, "w_mani", self.w_mani, 0.0)
        _check_number(s, "mani_ref", self.mani_ref, 0.0, lo_open=True)
        _check_number(s, "w_path", self.w_path, 0.0)
        _check_number(s, "path_points", self.path_points, 1, 1024, integer=True)
        _check_number(s, "seed", self.seed, 0, 2**31 - 1, integer=True)
        _check_number(s, "replan_m", self.replan_m, 0.0)
        _check_number(s, "replan_rad", self.replan_rad, 0.0)


@dataclass(frozen=True)
class KernelsConfig:
    """[mppi.kernels]: how the solve runs on its device (the same numbers whatever these are, to rounding)."""

    # One solve as one replayed graph: "auto" = on CUDA devices, plain launches on the CPU; "on"; "off".
    graph: str = "auto"
    # The kernels' floating-point type, the same kernel source built for either (solver_side.kernels.kernel_set):
    # "float32", "float64", or "auto" = float32 on CUDA devices, float64 on the CPU (docs/configuration.md).
    precision: str = "auto"
    # Threads per block of the reductions (eq. 18 sums, eq. 25) on CUDA; the CPU runs them one lane per block.
    block_dim: int = 128
    # Threads per block of the rollout and trajectory kernels on CUDA: small blocks spread N x K threads over more
    # multiprocessors (the rollouts are latency-bound, float64). With fusion, the rollout + reduction block of one
    # sample has max(this, K rounded up to a power of two, at most 256) lanes: one lane per step.
    rollout_block_dim: int = 64
    # Fewer kernels per solve (solver_side/kernels; BENCHMARKS.md, issue 16): "off" = one kernel per stage (horizon,
    # sampling, rollout, reduce, update) and a copy each way; "on" = horizon + sampling in one kernel, rollout +
    # eq. 18/24's reduction in one kernel, the update kernel writing the result into the host's (pinned) buffer (no
    # copy out); "full" = "on" and the self-collision network's first layer evaluated per predicted state in the
    # rollout (no rollout_preactivation_kernel); "auto" = "on" on every device ("on" measured fastest on an H100:
    # p50 0.853 of "off", "full" 1.147, float32, N 128, K 64; BENCHMARKS.md, GPU section).
    # The same numbers either way, to rounding (bit for bit on the CPU, except "full"'s network).
    fusion: str = "auto"

    def __post_init__(self) -> None:
        s = "mppi.kernels"
        _check_choice(s, "graph", self.graph, ("auto", "on", "off"))
        _check_choice(s, "precision", self.precision, PRECISIONS)
        _check_choice(s, "fusion", self.fusion, FUSIONS)
        _check_number(s, "block_dim", self.block_dim, 1, 1024, integer=True)
        _check_number(s, "rollout_block_dim", self.rollout_block_dim, 32, 1024, integer=True)
        for name, lo in (("block_dim", 1), ("rollout_block_dim", 32)):
            v = getattr(self, name)
            if v & (v - 1):
                raise ConfigError(f"{s}.{name}", v, f"a power of two in [{lo}, 1024]")


@dataclass(frozen=True)
class MPPIConfig:
    """Single-instance MPPI (paper Algorithm 2, section III-A/B, eq. 24-25)."""

    samples: int = 128  # N rollouts, one of them the zero offset (section IV-B)
    steps: int = 64  # K prediction steps in all
    coarse_steps: int = 10  # K2 steps of dt2 at the end; the first K1 = K - K2 use dt1 (section IV-B: 54 + 10)
    dt1_s: float = 0.001  # step of the first segment [s], the robot's control period: = robot.period_s (Config)
    # A solver slower than the robot's tick (realtime: the robot holds each answer for several ticks) plans with
    # fine steps of slow_step_factor x dt1_s instead (not in the paper): with 1 ms steps its shortest horizon
    # (64 ms) is a few answers long, and the arm, arriving fast, circles the goal (docs/realtime.md, "A solver slower
    # than the tick"). The server switches when the median gap between the seqs of consecutive solved states over
    # the last 16 solves reaches slow_hold_ticks, and back at half of it. 1 = never.
    slow_step_factor: float = 2.0
    slow_hold_ticks: int = 4
    # Standard deviation of the constant acceleration offsets du_n per joint [rad/s^2] at the shortest horizon
    # (t_K = K dt1), and at the longest (dt2 = horizon.dt2_max_s); in between log(sigma) is interpolated linearly
    # in log(t_K). The paper gives no value; equal vectors give a constant sigma.
    sigma: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0, 4.0, 4.0, 4.0)
    sigma_long: tuple[float, ...] = (0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.4)
    # lambda of eq. 25: "fixed" = temperature (the paper: lambda = 1; u* is then nearly always the best sample,
    # ESS 1.00); "relative" (default) = temperature_relative times each solve's spread of the costs, mean(S~ of the
    # finite samples) - min S~, so that eq. 25 averages a few dozen samples whatever the cost scale. The default
    # since the goal-time target below made it pass the constraint scenarios (alone it fails local_minimum and
    # joint_limit_yaw: BENCHMARKS.md); PAPER_SETTINGS restores the paper's lambda = 1.
    temperature_mode: str = "relative"
    temperature: float = 1.0
    temperature_relative: float = 0.3  # kappa [-]
    exploration: float = 1.0  # v of eq. 24 (Upsilon = sqrt(v) I); 1 makes the du^T R du term vanish
    # Diagonal of the control-cost matrix R of eq. 24 [1/(rad/s^2)^2].
    control_cost: tuple[float, ...] = (0.01,) * NJ
    discount: float = 0.99  # gamma of the per-step discount gamma^k (section IV-B)
    ddq_max: float = 10.0  # |u*| clamp per joint [rad/s^2] (FR3 ddq_max, docs/fr3.md); at most safety.ddq_max
    # Plan within the robot's stop bound (not in the paper; shared/stop_bound.py, docs/paper_readings.md): every
    # sample's first acceleration is projected onto the joint guard's box (robot_side/safety.py) at the measured
    # state, made stricter by stop_bound_margin_rad of position margin and stop_bound_lag_s of reaction time, so
    # that the costs see the motion the robot will let happen and u* (their weighted mean) stays inside the box:
    # the robot's guard then stays a last resort. false: the paper's unbounded samples.
    stop_bound: bool = True
    # [rad], on top of safety.guard_margin_rad; small: eq. 32 keeps joints off their limits, the bound only the guard
    stop_bound_margin_rad: float = 0.005
    stop_bound_lag_s: float = 0.02  # [s], on top of the guard's reaction time
    seed: int = 0  # random seed of the sampler
    # The warm start u*_prev is reset to zero when the state's seq jumps by more than this many ticks (the solver
    # missed that much of the motion), or on a new robot session. Counted in ticks, not seconds, so that a
    # lockstep run stays deterministic however slow the machine.
    warm_start_max_gap: int = 50
    # How rollouts are sampled: "single_instance" (the paper's Algorithm 2: one constant offset du_n per rollout),
    # or the baselines in the same kernels and cost: "conventional" (Algorithm 1: an offset per step and sample,
    # the shifted previous solution as warm start) and "spline" (a cubic through two knots per rollout).
    method: str = "single_instance"
    # The sub-tables (their own sections): [mppi.informed], [mppi.goal_ik], [mppi.kernels].
    informed: InformedConfig = field(default_factory=InformedConfig)
    goal_ik: GoalIKConfig = field(default_factory=GoalIKConfig)
    kernels: KernelsConfig = field(default_factory=KernelsConfig)

    @property
    def fine_steps(self) -> int:
        """K1, the steps of dt1."""
        return self.steps - self.coarse_steps

    @property
    def control_steps(self) -> int:
        """How many accelerations per joint one rollout samples: 1 (single-instance), K (conventional), or the
        spline's knots."""
        return {"single_instance": 1, "conventional": self.steps, "spline": SPLINE_KNOTS}[self.method]

    def __post_init__(self) -> None:
        s = "mppi"
        _check_number(s, "samples", self.samples, 2, 1 << 16, integer=True)
        _check_number(s, "steps", self.steps, 1, 4096, integer=True)
        _check_number(s, "coarse_steps", self.coarse_steps, 0, self.steps, integer=True)
        _check_number(s, "dt1_s", self.dt1_s, 0.0, 1.0, lo_open=True)
        _check_number(s, "slow_step_factor", self.slow_step_factor, 1.0, 100.0)
        if self.slow_step_factor * self.dt1_s > 1.0:
            raise ConfigError(f"{s}.slow_step_factor", self.slow_step_factor,
                              f"at most {1.0 / self.dt1_s:g} (slow_step_factor x mppi.dt1_s <= 1 s)")
        _check_number(s, "slow_hold_ticks", self.slow_hold_ticks, 2, 1 << 20, integer=True)
        # per-joint vectors: their length is checked against model.robot by Config
        object.__setattr__(self, "sigma", _check_vector(s, "sigma", self.sigma, None, lo=0.0, lo_open=True))
        object.__setattr__(self, "sigma_long", _check_vector(s, "sigma_long", self.sigma_long, None, lo=0.0,
                                                             lo_open=True))
        _check_number(s, "temperature", self.temperature, 0.0, lo_open=True)
        _check_choice(s, "temperature_mode", self.temperature_mode, ("fixed", "relative"))
        _check_number(s, "temperature_relative", self.temperature_relative, 0.0, lo_open=True)
        _check_number(s, "exploration", self.exploration, 0.0, lo_open=True)
        object.__setattr__(self, "control_cost", _check_vector(s, "control_cost", self.control_cost, None, lo=0.0))
        _check_number(s, "discount", self.discount, 0.0, 1.0, lo_open=True)
        _check_number(s, "ddq_max", self.ddq_max, 0.0, lo_open=True)
        _check_number(s, "seed", self.seed, 0, 2**31 - 1, integer=True)
        _check_choice(s, "method", self.method, SAMPLING_METHODS)
        _check_bool(s, "stop_bound", self.stop_bound)
        _check_number(s, "stop_bound_margin_rad", self.stop_bound_margin_rad, 0.0, 0.5)
        _check_number(s, "stop_bound_lag_s", self.stop_bound_lag_s, 0.0, 1.0)
        for name, cls in (("informed", InformedConfig), ("goal_ik", GoalIKConfig), ("kernels", KernelsConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"mppi.{name}", getattr(self, name), f"a [mppi.{name}] table ({cls.__name__})")
        applies = self.method == "single_instance" and self.samples >= 3 + len(self.informed.fractions)
        for name in ("informed", "goal_ik"):  # "auto": on where it applies (resolved here, so "on"/"off" below)
            sub = getattr(self, name)
            if sub.mode == "auto":
                object.__setattr__(self, name, dataclasses.replace(sub, mode="on" if applies else "off"))
        if self.goal_ik.mode == "on" and self.method != "single_instance":
            raise ConfigError("mppi.goal_ik.mode", self.goal_ik.mode, "'off' unless mppi.method is 'single_instance'")
        if self.informed.mode == "on" and self.method != "single_instance":
            raise ConfigError("mppi.informed.mode", self.informed.mode,
                              "'off' unless mppi.method is 'single_instance'")
        if self.informed.mode == "on" and self.samples < 3 + len(self.informed.fractions):
            raise ConfigError("mppi.samples", self.samples, f"at least {3 + len(self.informed.fractions)} with "
                              "mppi.informed.mode on (the zero sample, the braking one, one per informed fraction, "
                              "one random)")
        _check_number(s, "warm_start_max_gap", self.warm_start_max_gap, 1, integer=True)


@dataclass(frozen=True)
class HorizonConfig:
    """Dynamic time horizon (section III-C, eq. 26-27; docs/paper_readings.md gives the corrected eq. 27)."""

    mode: str = "dynamic"  # "dynamic" (eq. 27) or "fixed" (dt2 = fixed_dt2_s, as in Fig. 11/12's Case 1)
    # max(dt_k2) [s] (section IV-B: 1 ms ... 250 ms, the paper's 0.25 in PAPER_SETTINGS). 0.1 (horizon at most
    # 1.05 s) makes random goals faster (the arm closes the distance at about the horizon's pace); alone it leaves
    # Fig. 12's local minimum unescaped, with the goal-time target (mppi.goal_ik) it passes (BENCHMARKS.md)
    dt2_max_s: float = 0.1
    fixed_dt2_s: float = 0.02  # dt2 in "fixed" mode [s]
    e_b1: float = 0.6  # eB1 of eq. 27
    e_b2: float = 0.0125  # eB2 of eq. 27
    ori_weight: float = 0.02  # gamma of eq. 26 (weight of e_ori in e_cur; not given by the paper)

    def __post_init__(self) -> None:
        s = "horizon"
        _check_choice(s, "mode", self.mode, ("dynamic", "fixed"))
        _check_number(s, "dt2_max_s", self.dt2_max_s, 0.0, 10.0, lo_open=True)
        _check_number(s, "fixed_dt2_s", self.fixed_dt2_s, 0.0, 10.0, lo_open=True)
        _check_number(s, "e_b2", self.e_b2, 0.0)
        _check_number(s, "e_b1", self.e_b1, self.e_b2, lo_open=True)
        _check_number(s, "ori_weight", self.ori_weight, 0.0)


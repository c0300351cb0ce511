"""All parameters of simppi in one validated configuration: frozen dataclasses, a TOML file, flag overrides.

One file configures both sides; each side reads the sections it needs. A value is validated where it is defined
(``__post_init__``), and a bad one raises :class:`~shared.errors.ConfigError` naming the dotted field and what
would be valid, before anything moves.

Layout (TOML tables)::

    [model]            robot model: controlled frame, limit set
    [mppi]             samples, steps, noise, temperature, ... (paper Algorithm 2, eq. 24-25)
    [horizon]          dynamic time horizon (eq. 26-27)
    [cost.tracking]    eq. 28          [cost.damping]  eq. 29       [cost.limits]  eq. 31-33
    [cost.self_collision] eq. 34       [cost.manipulability] eq. 35  [cost.centering] eq. 36-37
    [cost.collision]   obstacles (not in the paper; docs/collision.md)
    [server]           solver side: endpoint, device, budget, CURVE keys, fault injection (tests)
    [robot]            robot side: loop mode, deadlines, watchdog, CURVE keys, live endpoint, scene file
    [brake]            braking to rest and holding
    [safety]           the robot's own envelope: torque clamp and rate limit, joint position/velocity guard
    [law]              control law eq. 39-40
    [plant]            the simulated plant's joint dynamics

Overrides are ``section.field=value`` strings, the value in TOML syntax (``mppi.samples=256``,
``mppi.sigma=[1,1,1,1,2,2,2]``, ``law.form="integrated_reference"``).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, get_type_hints

from shared.arm import arms, register_arm_file
from shared.arm_file import MAX_JOINTS  # the kernels' limit (solver_side.kernels.self_collision.MAX_DOF)
from shared.errors import ConfigError
from shared.robot_model import READY_Q

NJ = 7  # joints of the FR3
# Every per-joint vector (mppi.sigma, mppi.sigma_long, mppi.control_cost, robot.start_q, plant.damping as a list)
# must have one entry per joint of the chosen robot (shared.arm.arms[model.robot].dof).
SAMPLING_METHODS = ("single_instance", "conventional", "spline")
PRECISIONS = ("auto", "float32", "float64")  # mppi.precision; "auto" is resolved per device by the solver
FUSIONS = ("auto", "off", "on", "full")  # mppi.fusion; "auto" is resolved per device by the solver
SPLINE_KNOTS = 2  # knots per rollout of mppi.method = "spline" (paper section IV-C, after ref. [45])
AUTO_OFF_ON = ("auto", "off", "on")
# server.auth, robot.auth, robot.goal_auth: "curve" (the default: ZeroMQ CURVE with the key store's keys, made on
# first use, or the curve_* key files when set; shared.keystore) or "none" (plain ZeroMQ, asked for by name, warned)
AUTH_MODES = ("curve", "none")
# The defaults are simppi's ("setting B" of BENCHMARKS.md, picked by scripts/bench_goals.py on random 6-D goals):
# the goal-time joint target with informed samples and their guide, eq. 25's lambda relative to the cost spread,
# a horizon of at most 1.05 s and w_ori = 50. These overrides restore the paper's own settings (lambda = 1, purely
# random samples, dt2 up to 0.25 s, w_ori = 10, samples not bounded by the robot's stop bound, no self-distance
# term), for the comparisons that need them: `--set` each, or load_config(overrides=[*PAPER_SETTINGS, ...]).
PAPER_SETTINGS: tuple[str, ...] = (
    'mppi.temperature_mode="fixed"', 'mppi.goal_ik="off"', 'mppi.informed="off"', "mppi.informed_guide_w=0.0",
    "mppi.informed_guide_fade=0.0", "horizon.dt2_max_s=0.25", "cost.tracking.w_ori=10.0", "mppi.slow_step_factor=1.0",
    "mppi.stop_bound=false", "cost.self_distance.enabled=false",
)


# ----------------------------------------------------------------------------------------------------------------
# validation helpers: each raises ConfigError(dotted field, value, what is valid)


def _check_number(section: str, name: str, value: Any, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False, integer: bool = False) -> None:
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        raise ConfigError(f"{section}.{name}", value, _range_text(kind, lo, hi, lo_open))
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ConfigError(f"{section}.{name}", value, _range_text(kind, lo, hi, lo_open))
    if hi is not None and value > hi:
        raise ConfigError(f"{section}.{name}", value, _range_text(kind, lo, hi, lo_open))


def _range_text(kind: str, lo: float | None, hi: float | None, lo_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"{kind} in {'(' if lo_open else '['}{lo}, {hi}]"
    if lo is not None:
        return f"{kind} {'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{kind} <= {hi}"
    return f"a finite {kind}"


def check_vector(field: str, value: Any, n: int | None = NJ, lo: float | None = None,
                 lo_open: bool = False) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats (each above ``lo`` if given), else ConfigError for ``field``.
    ``n = None`` takes 1 to MAX_JOINTS entries (a per-joint vector whose length Config checks against the robot)."""
    count = f"{n}" if n is not None else f"1 to {MAX_JOINTS}"
    valid = f"a list of {count} finite numbers" + (f" {'>' if lo_open else '>='} {lo}" if lo is not None else "")
    if not isinstance(value, (list, tuple)) or (
            len(value) != n if n is not None else not 1 <= len(value) <= MAX_JOINTS):
        raise ConfigError(field, value, valid)
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(field, value, valid)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise ConfigError(field, value, valid)
    return tuple(float(v) for v in value)


def _check_vector(section: str, name: str, value: Any, n: int | None = NJ, lo: float | None = None,
                  lo_open: bool = False) -> tuple[float, ...]:
    return check_vector(f"{section}.{name}", value, n, lo, lo_open)


def _check_choice(section: str, name: str, value: Any, choices: Iterable[str]) -> None:
    choices = tuple(choices)
    if value not in choices:
        raise ConfigError(f"{section}.{name}", value, f"one of {choices}")


def _check_bool(section: str, name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{section}.{name}", value, "true or false")


# ----------------------------------------------------------------------------------------------------------------
# sections


@dataclass(frozen=True)
class ModelConfig:
    """The robot model both sides use."""

    # an arm of shared.arm.arms: "fr3" and "ur5" (the shipped arm files shared/arms/fr3.toml, ur5.toml),
    # "planar2" (the 2-DoF planar arm of the paper's Table II, shared/planar_arm.py;
    # shared.planar_arm.planar_config gives a complete configuration for it), or the name of model.arm's file
    robot: str = "fr3"
    # an arm file (TOML, shared/arm_file.py, docs/arms.md): read, checked and registered under its name, which
    # model.robot then is; "" = none (model.robot names a shipped arm)
    arm: str = ""
    # controlled frame; "" = the arm's default (the FR3's flange panda_link8, docs/paper_readings.md)
    frame: str = ""
    # the arm's limit set; "" = its default (the FR3's "fr3": robot system < 5.9.0; "fr3_wide": >= 5.9.0)
    limits: str = ""

    @property
    def dof(self) -> int:
        return arms[self.robot].dof

    def __post_init__(self) -> None:
        if not isinstance(self.arm, str):
            raise ConfigError("model.arm", self.arm, "the path of an arm file (TOML), or \"\" for none")
        if self.arm:
            path = str(Path(self.arm).expanduser().resolve())
            name = register_arm_file(path).name
            object.__setattr__(self, "arm", path)
            if self.robot != name:
                raise ConfigError("model.robot", self.robot, f"{name!r}, the name of model.arm's file {self.arm} "
                                  "(or leave model.robot out)")
        _check_choice("model", "robot", self.robot, arms)
        arm = arms[self.robot]
        if not isinstance(self.frame, str):
            raise ConfigError("model.frame", self.frame, f"the name of a frame of the {self.robot} model, or \"\" "
                              "for its default")
        object.__setattr__(self, "frame", self.frame or arm.frame)
        if not isinstance(self.limits, str):
            raise ConfigError("model.limits", self.limits, f"one of {arm.limit_sets} (model.robot = "
                              f"{self.robot!r}), or \"\" for {arm.limit_sets[0]!r}")
        object.__setattr__(self, "limits", self.limits or arm.limit_sets[0])
        _check_choice("model", "limits", self.limits, arm.limit_sets)


@dataclass(frozen=True)
class MPPIConfig:
    """Single-instance MPPI (paper Algorithm 2, section III-A/B, eq. 24-25)."""

    samples: int = 128  # N rollouts, one of them the zero offset (section IV-B)
    steps: int = 64  # K prediction steps in all
    coarse_steps: int = 10  # K2 steps of dt2 at the end; the first K1 = K - K2 use dt1 (section IV-B: 54 + 10)
    dt1_s: float = 0.001  # step of the first segment [s], the robot's control period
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
    ddq_max: float = 10.0  # |u*| clamp per joint [rad/s^2] (FR3 ddq_max, docs/fr3.md)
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
    # Informed samples (solver_side/kernels/informed.py; not in the paper): "on" overwrites rollout 1 with a braking
    # acceleration (-dq / t_K) and rollouts 2.. with a damped-least-squares landing on the goal at each fraction of
    # the horizon t_K in informed_fractions; eq. 25 weighs them by their predicted cost like any sample.
    # single_instance only. "auto" (default): "on" for single_instance with enough samples (see the check below),
    # "off" otherwise; "off" keeps the paper's purely random samples.
    informed: str = "auto"
    informed_fractions: tuple[float, ...] = (0.5, 1.0, 2.0)
    informed_damping: float = 0.05  # mu of J^T (J J^T + mu^2 I)^-1 [-]
    informed_iterations: int = 8  # damped least-squares IK steps toward the landing target
    informed_limit_margin_rad: float = 0.1  # the landing target stays this far inside the joint limits
    # With informed "on" and this > 0, the tracking term of every rollout step also holds
    # informed_guide_w * |theta - q_IK|^2 [1/rad^2], q_IK the landing's IK target: a joint-space pull that
    # carries the arm through reconfigurations the task-space cost alone holds back (0: off). 100: BENCHMARKS.md,
    # random goals (setting B).
    informed_guide_w: float = 100.0
    # The guide's weight fades with eq. 26's e_cur on the measured state: w_guide * e^2 / (e^2 + fade^2), so the
    # final approach is the paper's task-space cost alone (0: no fade, the full weight at every e_cur). The guide has
    # its own term in the per-term accounting ("guide", Planner.term_breakdown).
    informed_guide_fade: float = 0.05
    # The goal-time joint target q* (solver_side/kernels/goal_ik.py; not in the paper): "on" solves a multi-start
    # damped least-squares IK once per goal (goal_ik_restarts threads: the measured q and fixed configurations
    # drawn inside the limits from goal_ik_seed), picks q* by the score documented there (joint-space distance
    # at dq_max, limit margin, manipulability, a straight joint line free by the self-collision network), and
    # keeps it until the goal moves by more than goal_ik_replan_m / goal_ik_replan_rad. The informed samples
    # (informed = "on") then land on q* and the guide term (informed_guide_w, informed_guide_fade) pulls toward
    # it. single_instance only; "auto" (default) resolves as informed's "auto" does.
    goal_ik: str = "auto"
    # A moving goal (the state's goal_vel not zero: a streamed reference): false (default) solves no q* for it and
    # turns the guide term and the informed samples off on those solves (rows 1.. stay random samples); a tracked
    # reference needs no reconfiguration, and a q* re-solved every goal_ik_replan_m pulls the arm off the path
    # (docs/results.md, Fig. 10). true: as for a goal at rest. The goal at rest again (goal_vel zero) gets its q*.
    moving_goal_guide: bool = False
    goal_ik_restarts: int = 128
    goal_ik_iterations: int = 100
    goal_ik_damping: float = 0.05  # mu [-]
    goal_ik_max_step_rad: float = 0.2  # largest joint entry of one IK step
    goal_ik_limit_margin_rad: float = 0.1  # the IK iterates (and q*) stay this far inside the limits
    goal_ik_tol_m: float = 1e-4  # a restart converged: final position error below this ...
    goal_ik_tol_rad: float = 1e-3  # ... and rotation angle below this
    goal_ik_w_margin: float = 1.0  # score: weight of the limit-margin shortfall, reference margin [rad]
    goal_ik_margin_ref_rad: float = 0.3
    goal_ik_w_mani: float = 1.0  # score: weight of the manipulability shortfall below goal_ik_mani_ref
    goal_ik_mani_ref: float = 0.05
    goal_ik_w_path: float = 10.0  # score: weight of the colliding fraction of the straight joint line
    goal_ik_path_points: int = 16
    goal_ik_seed: int = 0  # of the restarts' fixed start configurations
    goal_ik_replan_m: float = 0.001  # a goal change: the goal moved more than this [m] ...
    goal_ik_replan_rad: float = 0.01  # ... or turned more than this [rad] since q* was solved
    # The warm start u*_prev is reset to zero when the state's seq jumps by more than this many ticks (the solver
    # missed that much of the motion), or on a new robot session. Counted in ticks, not seconds, so that a
    # lockstep run stays deterministic however slow the machine.
    warm_start_max_gap: int = 50
    # How rollouts are sampled: "single_instance" (the paper's Algorithm 2: one constant offset du_n per rollout),
    # or the baselines in the same kernels and cost: "conventional" (Algorithm 1: an offset per step and sample,
    # the shifted previous solution as warm start) and "spline" (a cubic through two knots per rollout).
    method: str = "single_instance"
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
        _check_choice(s, "informed", self.informed, AUTO_OFF_ON)
        _check_choice(s, "goal_ik", self.goal_ik, AUTO_OFF_ON)
        _check_bool(s, "moving_goal_guide", self.moving_goal_guide)
        _check_bool(s, "stop_bound", self.stop_bound)
        _check_number(s, "stop_bound_margin_rad", self.stop_bound_margin_rad, 0.0, 0.5)
        _check_number(s, "stop_bound_lag_s", self.stop_bound_lag_s, 0.0, 1.0)
        object.__setattr__(self, "informed_fractions", _check_vector(s, "informed_fractions",
                                                                     self.informed_fractions, None, lo=0.0,
                                                                     lo_open=True))
        _check_number(s, "informed_damping", self.informed_damping, 0.0, lo_open=True)
        _check_number(s, "informed_iterations", self.informed_iterations, 1, 1000, integer=True)
        _check_number(s, "informed_limit_margin_rad", self.informed_limit_margin_rad, 0.0)
        _check_number(s, "informed_guide_w", self.informed_guide_w, 0.0)
        _check_number(s, "informed_guide_fade", self.informed_guide_fade, 0.0)
        _check_number(s, "goal_ik_restarts", self.goal_ik_restarts, 1, 4096, integer=True)
        _check_number(s, "goal_ik_iterations", self.goal_ik_iterations, 1, 10000, integer=True)
        _check_number(s, "goal_ik_damping", self.goal_ik_damping, 0.0, lo_open=True)
        _check_number(s, "goal_ik_max_step_rad", self.goal_ik_max_step_rad, 0.0, lo_open=True)
        _check_number(s, "goal_ik_limit_margin_rad", self.goal_ik_limit_margin_rad, 0.0)
        _check_number(s, "goal_ik_tol_m", self.goal_ik_tol_m, 0.0, lo_open=True)
        _check_number(s, "goal_ik_tol_rad", self.goal_ik_tol_rad, 0.0, lo_open=True)
        _check_number(s, "goal_ik_w_margin", self.goal_ik_w_margin, 0.0)
        _check_number(s, "goal_ik_margin_ref_rad", self.goal_ik_margin_ref_rad, 0.0, lo_open=True)
        _check_number(s, "goal_ik_w_mani", self.goal_ik_w_mani, 0.0)
        _check_number(s, "goal_ik_mani_ref", self.goal_ik_mani_ref, 0.0, lo_open=True)
        _check_number(s, "goal_ik_w_path", self.goal_ik_w_path, 0.0)
        _check_number(s, "goal_ik_path_points", self.goal_ik_path_points, 1, 1024, integer=True)
        _check_number(s, "goal_ik_seed", self.goal_ik_seed, 0, 2**31 - 1, integer=True)
        _check_number(s, "goal_ik_replan_m", self.goal_ik_replan_m, 0.0)
        _check_number(s, "goal_ik_replan_rad", self.goal_ik_replan_rad, 0.0)
        applies = self.method == "single_instance" and self.samples >= 3 + len(self.informed_fractions)
        for name in ("informed", "goal_ik"):  # "auto": on where it applies (resolved here, so "on"/"off" below)
            if getattr(self, name) == "auto":
                object.__setattr__(self, name, "on" if applies else "off")
        if self.goal_ik == "on" and self.method != "single_instance":
            raise ConfigError("mppi.goal_ik", self.goal_ik, "'off' unless mppi.method is 'single_instance'")
        if self.informed == "on" and self.method != "single_instance":
            raise ConfigError("mppi.informed", self.informed, "'off' unless mppi.method is 'single_instance'")
        if self.informed == "on" and self.samples < 3 + len(self.informed_fractions):
            raise ConfigError("mppi.samples", self.samples, f"at least {3 + len(self.informed_fractions)} with "
                              "mppi.informed on (the zero sample, the braking one, one per informed fraction, "
                              "one random)")
        _check_number(s, "warm_start_max_gap", self.warm_start_max_gap, 1, integer=True)
        _check_choice(s, "graph", self.graph, ("auto", "on", "off"))
        _check_choice(s, "precision", self.precision, PRECISIONS)
        _check_choice(s, "fusion", self.fusion, FUSIONS)
        _check_number(s, "block_dim", self.block_dim, 1, 1024, integer=True)
        _check_number(s, "rollout_block_dim", self.rollout_block_dim, 32, 1024, integer=True)
        for name in ("block_dim", "rollout_block_dim"):
            v = getattr(self, name)
            if v & (v - 1):
                raise ConfigError(f"mppi.{name}", v, "a power of two in [1, 1024]" if name == "block_dim"
                                  else "a power of two in [32, 1024]")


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


@dataclass(frozen=True)
class TrackingCost:
    """Goal tracking, eq. 28 (weights and bounds are not given by the paper: chosen here)."""

    enabled: bool = True
    # "eq28": the paper's cost (L1 errors of eq. 26, piecewise in e_pos); "eq43": STORM's pose cost
    # w_pos ||p_goal - p||^2 + w_ori ||I - R_goal^T R||_F^2 (section IV-D, for the comparisons); "eq41": the
    # planar arm's quadratic position cost of Table II, Q1 = w_pos at every step (eq. 41) plus Q2 = w_terminal at
    # the last (eq. 42), no orientation term (eq. 41's u^T R u is mppi.control_cost through eq. 24)
    form: str = "eq28"
    w_pos: float = 300.0  # weight of e_pos (L1 position error [m])
    w_ori: float = 50.0  # weight of e_ori (sum of |R_goal - R| entries); 50: BENCHMARKS.md, random goals (10 before)
    rho_goal: float = 20.0  # added rho_goal (b1 < e_pos <= b2) or rho_goal^2 (e_pos > b2)
    b1_m: float = 0.01  # inner bound on e_pos [m]
    b2_m: float = 0.1  # outer bound on e_pos [m]
    w_terminal: float = 0.0  # Q2 of eq. 42 [1/m^2] (form "eq41" only)
    # A moving goal (a reference trajectory, Fig. 10; not in the paper): the state carries the goal's velocity,
    # and prediction step k is costed against the goal extrapolated min(t_k, lookahead_s) ahead along it
    # (p + v tau, Exp(w tau) R). 0: every step against the goal as it is now. A goal at rest is unaffected.
    lookahead_s: float = 0.25

    def __post_init__(self) -> None:
        s = "cost.tracking"
        _check_number(s, "lookahead_s", self.lookahead_s, 0.0, 10.0)
        _check_bool(s, "enabled", self.enabled)
        _check_choice(s, "form", self.form, ("eq28", "eq43", "eq41"))
        for name in ("w_pos", "w_ori", "rho_goal", "w_terminal"):
            _check_number(s, name, getattr(self, name), 0.0)
        _check_number(s, "b1_m", self.b1_m, 0.0)
        _check_number(s, "b2_m", self.b2_m, self.b1_m)


@dataclass(frozen=True)
class DampingCost:
    """Damping near the goal, eq. 29: rho_v * sum_i |dtheta_i - dtheta_goal_i| when e_cur <= b3. dtheta_goal is 0
    for a goal at rest (eq. 29 as written); for a moving goal (goal_vel not 0) and about_goal, it is the joint
    velocity that carries the flange with the goal, J^T (J J^T + mu^2 I)^-1 goal_vel at the measured q (not in the
    paper: damping about 0 resists the motion a reference needs, and without damping a redundant arm's null-space
    velocity drifts while it tracks; docs/results.md, Fig. 10)."""

    enabled: bool = True
    rho_v: float = 0.1  # [1/(rad/s)]
    b3: float = 0.05  # threshold on the measured e_cur (eq. 26)
    about_goal: bool = True  # a moving goal: damp about dtheta_goal (false: about 0, eq. 29 as written)
    # damping of the pseudo-inverse in dtheta_goal [-]: J^+ shrinks a singular value s by s^2 / (s^2 + mu^2), so a
    # large mu under-states the velocity the reference needs and eq. 29 holds the arm back (dev, Fig. 10's 6 s
    # reference: 0.6931 mm average error at mu = 0.2, 0.2332 at 0.05, 0.1327 at 0.01, 0.13 at 0.003)
    mu: float = 0.01

    def __post_init__(self) -> None:
        s = "cost.damping"
        _check_bool(s, "enabled", self.enabled)
        _check_number(s, "rho_v", self.rho_v, 0.0)
        _check_number(s, "b3", self.b3, 0.0)
        _check_bool(s, "about_goal", self.about_goal)
        _check_number(s, "mu", self.mu, 0.0, lo_open=True)


@dataclass(frozen=True)
class LimitCost:
    """Joint position and velocity limits, eq. 31-33 (direction-aware eq. 32, docs/paper_readings.md)."""

    enabled: bool = True
    rho_lim: float = 1000.0  # per joint beyond a position or velocity limit
    rho_v: float = 100.0  # times the velocity pushing further beyond a position limit [1/(rad/s)]
    # theta_max and theta_min of eq. 32 are taken this far inside the FR3 limits [rad] (0 = the limits
    # themselves): a 64 ms horizon alone sees a fast joint reach its stop too late to brake before it.
    margin_rad: float = 0.05

    def __post_init__(self) -> None:
        s = "cost.limits"
        _check_bool(s, "enabled", self.enabled)
        _check_number(s, "rho_lim", self.rho_lim, 0.0)
        _check_number(s, "rho_v", self.rho_v, 0.0)
        _check_number(s, "margin_rad", self.margin_rad, 0.0, 0.5)


@dataclass(frozen=True)
class SelfCollisionCost:
    """Self-collision, eq. 34: rho when the network (shared.self_collision) predicts a collision."""

    enabled: bool = True
    rho: float = 1000.0  # rho_self-coll
    # weights file; "" = the arm's shipped one (shared.self_collision.weights_path: shared/data/self_collision.npz for
    # the FR3, shared/data/ur5_self_collision.npz for the UR5); the solver refuses a file trained for another arm
    network: str = ""

    def __post_init__(self) -> None:
        s = "cost.self_collision"
        _check_bool(s, "enabled", self.enabled)
        _check_number(s, "rho", self.rho, 0.0)
        if not isinstance(self.network, str):
            raise ConfigError(f"{s}.network", self.network, "a path to a weights file, or \"\" for the shipped one")


@dataclass(frozen=True)
class ManipulabilityCost:
    """Manipulability, eq. 35 generalised: w_mani * max(0, 1 - m / reference), m = sqrt(det(J J^T)).

    reference = 1 is eq. 35 as written (m stays below about 0.12 for the FR3, so the clip never acts); a smaller
    reference makes the term act only near singularities, where the linear form instead pulls at every pose and
    costs accuracy at the goal (BENCHMARKS.md)."""

    enabled: bool = True
    w: float = 100.0  # w_mani
    reference: float = 0.03

    def __post_init__(self) -> None:
        _check_bool("cost.manipulability", "enabled", self.enabled)
        _check_number("cost.manipulability", "w", self.w, 0.0)
        _check_number("cost.manipulability", "reference", self.reference, 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class CenteringCost:
    """Joint centering, eq. 36-37: w_cen * sum_i (theta_cen_i - theta_i)^2, theta_cen the middle of the limits."""

    enabled: bool = True
    w: float = 0.1  # w_cen [1/rad^2]

    def __post_init__(self) -> None:
        _check_bool("cost.centering", "enabled", self.enabled)
        _check_number("cost.centering", "w", self.w, 0.0)


@dataclass(frozen=True)
class CollisionCost:
    """Obstacles (issue 15; not in the paper): for each arm sphere (shared.link_spheres) and each obstacle of the
    world (shared.world) at signed distance d, weight * (margin_m - d)^2 / margin_m^2 while d < margin_m, plus
    contact_cost while d < 0; summed over the pairs of each predicted state like eq. 34 (docs/collision.md). With
    no obstacles it costs nothing; an arm without link spheres (planar2) has no such term."""

    enabled: bool = True
    weight: float = 100.0  # w: the cost of one pair at contact (d = 0), falling to 0 at d = margin_m
    margin_m: float = 0.05  # safety margin [m]: no cost beyond it
    contact_cost: float = 1000.0  # added per overlapping pair (d < 0), as rho_self-coll of eq. 34
    spheres: str = ""  # link spheres file; "" = the shipped one covering the meshes and the plant's primitives
    # where the term is computed: "on", its own stage before the cost kernels, a block per (sample, evaluated step)
    # whose 32 lanes split the obstacles, each lane walking the chain for its own; "off", inside the cost kernels,
    # each evaluated state's obstacles one after another in one thread; "auto", "on" on CUDA and "off" on the CPU
    # (where a block is one lane: the same work plus a launch, measured no faster; docs/collision.md). The same
    # value either way; with no obstacles neither does any collision work
    parallel: str = "auto"

    def __post_init__(self) -> None:
        s = "cost.collision"
        _check_bool(s, "enabled", self.enabled)
        _check_choice(s, "parallel", self.parallel, AUTO_OFF_ON)
        _check_number(s, "weight", self.weight, 0.0)
        _check_number(s, "margin_m", self.margin_m, 0.0, 1.0, lo_open=True)
        _check_number(s, "contact_cost", self.contact_cost, 0.0)
        if not isinstance(self.spheres, str):
            raise ConfigError(f"{s}.spheres", self.spheres, "a path to a link spheres file, or \"\" for the shipped "
                              "one (shared/data/<arm>_link_spheres_plant.json)")


@dataclass(frozen=True)
class SelfDistanceCost:
    """The robot's self-distance brake kept a last resort (not in the paper; solver_side/kernels/self_distance.py,
    docs/cost_terms.md): at every strided predicted state the solver takes the configuration where the arm would
    come to rest if it braked there (the robot's prediction, robot_side/self_guard.py, from the same [safety] and
    [brake] settings) and, over the sphere pairs the robot's guard checks, adds

        weight ((m - d) / extra_margin_m)^2 per pair of clearance d < m,  m = safety.self_margin_m + extra_margin_m

    (weight at the robot's margin, growing beyond). An arm without link spheres (planar2) has no such term.

    On by default (off in PAPER_SETTINGS: the paper has no such term); ``cost.self_distance.enabled = false`` turns
    it off. BENCHMARKS.md, "The self-distance term", has what it costs and what it changes."""

    enabled: bool = True
    weight: float = 100.0  # the cost of one pair at the robot's margin (d = safety.self_margin_m)
    extra_margin_m: float = 0.005  # [m] the hinge starts this far outside the robot's margin (stricter than it)

    def __post_init__(self) -> None:
        s = "cost.self_distance"
        _check_bool(s, "enabled", self.enabled)
        _check_number(s, "weight", self.weight, 0.0)
        _check_number(s, "extra_margin_m", self.extra_margin_m, 0.0, 0.5, lo_open=True)


@dataclass(frozen=True)
class CostConfig:
    """All cost terms. ``fine_stride``: the self-collision (eq. 34), manipulability (eq. 35) and obstacle collision
    terms, which change little within the 1 ms steps, are evaluated at every fine_stride-th step of the dt1 segment
    (and its last step), each standing for the steps since the previous evaluation; every dt2 step is evaluated.
    1 evaluates every term at every predicted state, the paper's plain sum (eq. 18). The default 6 is the value the
    constraint scenarios pass with (docs/scenarios.md: with 1, local_minimum's third goal is still 0.0136 rad off
    after its 6 s)."""

    fine_stride: int = 6
    tracking: TrackingCost = field(default_factory=TrackingCost)
    damping: DampingCost = field(default_factory=DampingCost)
    limits: LimitCost = field(default_factory=LimitCost)
    self_collision: SelfCollisionCost = field(default_factory=SelfCollisionCost)
    manipulability: ManipulabilityCost = field(default_factory=ManipulabilityCost)
    centering: CenteringCost = field(default_factory=CenteringCost)
    collision: CollisionCost = field(default_factory=CollisionCost)
    self_distance: SelfDistanceCost = field(default_factory=SelfDistanceCost)

    def __post_init__(self) -> None:
        _check_number("cost", "fine_stride", self.fine_stride, 1, 1000, integer=True)


@dataclass(frozen=True)
class ServerConfig:
    """The solver process."""

    endpoint: str = "tcp://127.0.0.1:5555"  # bound by the solver, connected to by the robot
    device: str = "auto"  # "auto" (cuda:0 if present, else cpu), "cpu" or "cuda:N"
    budget_us: float = 1000.0  # a solve longer than this is counted as over budget [us]
    max_message_bytes: int = 1024  # larger messages are rejected unread
    # ZeroMQ CURVE (docs/auth.md), on by default: "curve" takes the solver's pair and the robots it
    # accepts from the key store (shared.keystore: keys_dir, else $SIMPPI_KEYS, else ~/.config/simppi/keys; made on
    # first use) unless the two key files below are set; "none" serves plain ZeroMQ to anyone, with a warning.
    auth: str = "curve"
    keys_dir: str = ""
    # Explicit key files instead of the store: the solver's secret key file (simppi-keygen writes NAME.key and
    # NAME.key_secret) and a directory of the robot public keys (*.key) it accepts. Both or neither.
    curve_secret_key: str = ""
    curve_authorized_keys: str = ""
    # Fault injection, for tests only: drop the reply to every n-th solve; hold the reply to every m-th solve
    # back by inject_delay_ms; at most inject_max_faults of each (0 = no limit). 0 = off.
    inject_drop_every: int = 0
    inject_delay_every: int = 0
    inject_delay_ms: float = 0.0
    inject_max_faults: int = 0
    # Sessions belong to the client that opened them (docs/protocol.md): another client takes over only after
    # the live one has sent nothing valid for this long [s]. A restarted robot waits this long, then is served.
    session_takeover_s: float = 0.5
    # Receiving: at most read_budget messages are read per solve, and at most client_decodes of one client are
    # decoded (past that only its newest is kept), so a flood neither starves the robot nor costs unbounded work.
    # ZeroMQ's ROUTER takes messages from its peers in turn, so the robot's state is among the first read; a
    # larger budget only lets a flood take more of the solver's time (scripts/bench_flood.py, BENCHMARKS.md).
    read_budget: int = 32
    client_decodes: int = 4
    # Before each blocking wait for the next state, busy-poll the socket this long [us]: a core to spare buys a
    # lower wake-up latency than the blocking poll's (BENCHMARKS.md, "Realtime round trip by hop"). 0 = block at
    # once (the default: on a machine with few cores a spinning solver starves the robot).
    poll_spin_us: float = 0.0
    # Robots served at once (docs/fleet.md): each its own session, and the states that arrived
    # for one turn solved as one batched solve (solver_side/fleet.py). 1 = one robot, the single-robot solve.
    robots: int = 1

    def __post_init__(self) -> None:
        s = "server"
        _check_number(s, "poll_spin_us", self.poll_spin_us, 0.0, 1_000_000.0)
        _check_number(s, "robots", self.robots, 1, 64, integer=True)
        _check_number(s, "session_takeover_s", self.session_takeover_s, 0.0, 3600.0, lo_open=True)
        _check_number(s, "read_budget", self.read_budget, 1, 1 << 20, integer=True)
        _check_number(s, "client_decodes", self.client_decodes, 1, self.read_budget if isinstance(
            self.read_budget, int) else None, integer=True)
        _check_endpoint(s, self.endpoint, wildcard_port=True)
        _check_key_pair(s, "curve_secret_key", self.curve_secret_key, "curve_authorized_keys",
                        self.curve_authorized_keys)
        _check_auth(s, "auth", self.auth, self.keys_dir, ("curve_secret_key", self.curve_secret_key))
        _check_number(s, "inject_drop_every", self.inject_drop_every, 0, integer=True)
        _check_number(s, "inject_delay_every", self.inject_delay_every, 0, integer=True)
        _check_number(s, "inject_delay_ms", self.inject_delay_ms, 0.0, 60_000.0)
        _check_number(s, "inject_max_faults", self.inject_max_faults, 0, integer=True)
        if self.inject_delay_every and not self.inject_delay_ms > 0:
            raise ConfigError("server.inject_delay_ms", self.inject_delay_ms,
                              "a delay > 0 [ms] when server.inject_delay_every is set")
        if not isinstance(self.device, str) or not (
            self.device in ("auto", "cpu", "cuda")
            or (self.device.startswith("cuda:") and self.device[5:].isdigit())
        ):
            raise ConfigError("server.device", self.device, "'auto', 'cpu', 'cuda' or 'cuda:N'")
        _check_number(s, "budget_us", self.budget_us, 0.0, lo_open=True)
        _check_number(s, "max_message_bytes", self.max_message_bytes, 64, 1 << 20, integer=True)


def _check_key_pair(section: str, name_a: str, a: Any, name_b: str, b: Any) -> None:
    """Two CURVE settings that must both be set (paths) or both be empty."""
    for name, value in ((name_a, a), (name_b, b)):
        if not isinstance(value, str):
            raise ConfigError(f"{section}.{name}", value, "a path, or \"\" for the key store")
    if bool(a) != bool(b):
        empty, given = (name_a, name_b) if not a else (name_b, name_a)
        raise ConfigError(f"{section}.{empty}", "", f"a path as well, since {section}.{given} is set (CURVE needs "
                                                    "both), or both \"\"")


def _check_auth(section: str, name: str, auth: Any, keys_dir: Any, key_file: tuple[str, str]) -> None:
    """An auth mode of AUTH_MODES, the key store a path (or "" for the default one), and no key file with "none"."""
    _check_choice(section, name, auth, AUTH_MODES)
    if not isinstance(keys_dir, str):
        raise ConfigError(f"{section}.keys_dir", keys_dir, "the key store's directory, or \"\" for $SIMPPI_KEYS, "
                          "else ~/.config/simppi/keys")
    if auth == "none" and key_file[1]:
        raise ConfigError(f"{section}.{name}", auth, f"\"curve\" (the default) while {section}.{key_file[0]} is set, "
                          "or clear the key files for plain ZeroMQ")


IPC_PATH_MAX = 107  # bytes of an ipc:// path: Linux's sizeof(sockaddr_un.sun_path) - 1 (ZeroMQ's IPC_PATH_MAX_LEN)


def _check_endpoint(section: str, endpoint: Any, wildcard_port: bool = False, name: str = "endpoint") -> None:
    valid = ("a ZeroMQ endpoint such as 'tcp://127.0.0.1:5555', 'tcp://*:5555' or 'ipc:///tmp/simppi', or "
             "'unix:///tmp/simppi.sock' (one host, Unix sockets)")
    if wildcard_port:
        valid += " (the solver may bind port '*': any free port)"
    if not isinstance(endpoint, str) or "://" not in endpoint:
        raise ConfigError(f"{section}.{name}", endpoint, valid)
    transport, _, address = endpoint.partition("://")
    if transport not in ("tcp", "ipc", "inproc", "unix") or not address:
        raise ConfigError(f"{section}.{name}", endpoint, valid)
    if transport == "unix":  # shared.unix_link: an absolute socket path (the live-goal endpoint stays ZeroMQ)
        if name != "endpoint" or not address.startswith("/") or len(address.encode()) > IPC_PATH_MAX:
            raise ConfigError(f"{section}.{name}", endpoint, f"an absolute unix:// path of at most {IPC_PATH_MAX} "
                              "bytes such as 'unix:///tmp/simppi.sock'" if name == "endpoint" else
                              "a ZeroMQ endpoint (tcp:// or ipc://): unix:// is for the solver link only")
    if transport == "ipc":  # a Unix socket path: at most IPC_PATH_MAX bytes; '*' (a fresh one) only to bind
        if len(address.encode()) > IPC_PATH_MAX or (address == "*" and not wildcard_port):
            raise ConfigError(f"{section}.{name}", endpoint, f"an ipc:// path of at most {IPC_PATH_MAX} bytes such "
                              f"as 'ipc:///tmp/simppi.ipc'" + (" or 'ipc://*'" if wildcard_port else ""))
    if transport == "tcp":
        host, sep, port = address.rpartition(":")
        if wildcard_port and port == "*":
            return
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"{section}.{name}", endpoint, valid)


SCHEMES = ("auto", "wait", "pipelined", "latest")  # robot.scheme


@dataclass(frozen=True)
class RobotConfig:
    """The robot process: the 1 kHz loop."""

    endpoint: str = "tcp://127.0.0.1:5555"  # the solver's endpoint
    # Where the robot takes live goals (shared.goal_protocol), e.g. "tcp://*:5560"; "" = off.
    goal_endpoint: str = ""
    mode: str = "realtime"  # "realtime" (wall clock) or "lockstep" (sim time advances when the command arrives)
    period_s: float = 0.001  # control period [s]
    deadline_us: float = 700.0  # a tick waits this long after its start for its command [us]
    # Watchdog: brake when no valid new command (on time or late) came for this long [ms] of loop time (ticks of
    # period_s: wall time in realtime, simulated time in lockstep). 5 ms suits a solver that answers within the
    # tick (GPU); a CPU solve takes several ms, so a realtime run with a CPU solver needs about 20 ms
    # (scripts/loopback_sim.py picks it; docs/safety.md).
    watchdog_ms: float = 5.0
    # A command for a state older than this many ticks is discarded, not applied.
    max_command_age_ticks: int = 10
    # How a realtime tick takes its command (docs/realtime.md, "Command schemes"; lockstep always waits for its own):
    #   "wait": send the state, wait until deadline_us for its answer (age 0);
    #   "pipelined": send the state, wait until deadline_us for the previous tick's answer or a newer one (age 1);
    #   "latest": never wait: use the newest command that has arrived, as old as max_command_age_ticks;
    #   "auto": probe the solver's round trip at start (probe_states states, the arm at rest, before it moves):
    #   "wait" ("pipelined" for a plant that sets the pace, a real FR3) if 9 in 10 probes were answered within
    #   deadline_us, else "latest" with the watchdog and the age
    #   bound sized from the probes (watchdog at most watchdog_max_ms); printed.
    # A tick whose command is older than the scheme's age bound (0, 1, or the sized bound) is a deadline miss.
    scheme: str = "auto"
    # "pipelined": the most a tick waits for the previous tick's answer when it is not there yet [us]
    pipelined_wait_us: float = 100.0
    # "auto": when the probe picks "latest", each state sent is predicted a round trip (the probe's p50, whole ticks)
    # ahead under the acceleration in use (eq. 16), so the answer is planned from where the arm is when it lands;
    # "off": states as measured.
    state_lead: str = "auto"
    watchdog_max_ms: float = 100.0  # "auto" never sizes the watchdog past this [ms]
    probe_states: int = 16  # "auto": round trips measured at start
    # A real-robot host (robot_side.host; all off by default): the cores the robot process runs on (e.g. [3]),
    # SCHED_FIFO priority 1-99 (0 = off), mlockall. Refused with a clear error where the host does not permit them.
    cpu_affinity: tuple[int, ...] = ()
    realtime_priority: int = 0
    lock_memory: bool = False
    # Valid new commands needed, with no watchdog-length gap between them, to leave the brake.
    resume_after_commands: int = 1
    startup_timeout_s: float = 120.0  # wait this long for the solver's first answer
    # Lockstep: a tick waits this long [s] of wall clock for its own command, then counts as a miss (simulated
    # time does not pass while it waits). Once the watchdog brakes, ticks wait one period each (paced), so a dead
    # solver never hangs the robot; any valid command brings the full wait back.
    lockstep_timeout_s: float = 30.0
    spin_us: float = 150.0  # realtime: sleep until this long before the next tick, then spin
    # While a tick waits for its command, busy-check the socket for up to this long [us] before sleeping in
    # select (lower wake-up latency for a core to spare; 0 = select at once, the default)
    wait_spin_us: float = 0.0
    start_q: tuple[float, ...] = READY_Q  # start configuration [rad]
    # ZeroMQ CURVE on the solver link, on by default (docs/auth.md): "curve" takes the robot's pair
    # and the solver's public key from the key store (shared.keystore: keys_dir, else $SIMPPI_KEYS, else
    # ~/.config/simppi/keys; the robot's pair made on first use) unless the two key files below are set; "none"
    # talks plain ZeroMQ, with a warning. goal_auth: the same for the live-goal endpoint, which serves with the
    # robot's pair and accepts the store's goal_clients/*.key.
    auth: str = "curve"
    goal_auth: str = "curve"
    keys_dir: str = ""
    # Explicit key files instead of the store: the robot's secret key file and the solver's public key file.
    curve_secret_key: str = ""
    curve_server_key: str = ""
    # The live-goal endpoint's explicit keys: its secret key file and a directory of the goal clients' public keys
    # (*.key) it accepts (docs/goals.md, "Live goals").
    goal_curve_secret_key: str = ""
    goal_curve_authorized_keys: str = ""
    # At most this many goal requests are served per tick (the rest wait for the next ticks, queued by ZeroMQ
    # up to its high-water mark): a flood of goals costs each tick a bounded amount of work.
    goal_requests_per_tick: int = 2
    # A TOML scene file of obstacles (shared.world.load_scene: [[obstacle]] tables) loaded at start; "" = none. With
    # a scene or a goal_endpoint the robot keeps a world (live obstacle requests change it) and the MuJoCo plant
    # simulates up to shared.world.W_MAX obstacles as mocap bodies.
    scene: str = ""

    def __post_init__(self) -> None:
        s = "robot"
        _check_number(s, "period_s", self.period_s, 1e-4, 0.1)  # first: the limits below are in periods
        if not isinstance(self.scene, str):
            raise ConfigError("robot.scene", self.scene, "the path of a TOML scene file, or \"\" for none")
        _check_endpoint(s, self.endpoint)
        if self.goal_endpoint:
            _check_endpoint(s, self.goal_endpoint, wildcard_port=True, name="goal_endpoint")
        _check_key_pair(s, "curve_secret_key", self.curve_secret_key, "curve_server_key", self.curve_server_key)
        _check_key_pair(s, "goal_curve_secret_key", self.goal_curve_secret_key, "goal_curve_authorized_keys",
                        self.goal_curve_authorized_keys)
        _check_auth(s, "auth", self.auth, self.keys_dir, ("curve_secret_key", self.curve_secret_key))
        _check_auth(s, "goal_auth", self.goal_auth, self.keys_dir, ("goal_curve_secret_key",
                                                                    self.goal_curve_secret_key))
        _check_number(s, "goal_requests_per_tick", self.goal_requests_per_tick, 1, 1024, integer=True)
        _check_number(s, "watchdog_ms", self.watchdog_ms, self.period_s * 1e3, 10_000.0)
        _check_choice(s, "mode", self.mode, ("realtime", "lockstep"))
        _check_number(s, "deadline_us", self.deadline_us, 0.0, self.period_s * 1e6, lo_open=True)
        _check_number(s, "max_command_age_ticks", self.max_command_age_ticks, 0, integer=True)
        _check_choice(s, "scheme", self.scheme, SCHEMES)
        _check_choice(s, "state_lead", self.state_lead, ("auto", "off"))
        _check_number(s, "pipelined_wait_us", self.pipelined_wait_us, 0.0, self.period_s * 1e6)
        _check_number(s, "watchdog_max_ms", self.watchdog_max_ms, self.watchdog_ms, 10_000.0)
        _check_number(s, "probe_states", self.probe_states, 1, 1000, integer=True)
        _check_number(s, "realtime_priority", self.realtime_priority, 0, 99, integer=True)
        _check_bool(s, "lock_memory", self.lock_memory)
        if not isinstance(self.cpu_affinity, (list, tuple)) or not all(
                isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 4096 for c in self.cpu_affinity):
            raise ConfigError("robot.cpu_affinity", self.cpu_affinity, "a list of core numbers (e.g. [2, 3]), or [] "
                              "for any core")
        object.__setattr__(self, "cpu_affinity", tuple(self.cpu_affinity))
        _check_number(s, "resume_after_commands", self.resume_after_commands, 1, integer=True)
        _check_number(s, "startup_timeout_s", self.startup_timeout_s, 0.0, lo_open=True)
        _check_number(s, "lockstep_timeout_s", self.lockstep_timeout_s, 0.0, lo_open=True)
        _check_number(s, "spin_us", self.spin_us, 0.0, self.period_s * 1e6)
        _check_number(s, "wait_spin_us", self.wait_spin_us, 0.0, self.period_s * 1e6)
        object.__setattr__(self, "start_q", _check_vector(s, "start_q", self.start_q, None))  # length: Config


@dataclass(frozen=True)
class LawConfig:
    """Control law eq. 39-40: tau = M(q) (kp (theta_d - theta) + kv (dtheta_d - dtheta)) + h(q, dq).

    form = "as_written": eq. 40 integrates from the measured state, so the law reduces to
    M (kp (dt dtheta + dt^2/2 ddtheta_d) + kv dt ddtheta_d) + h; kv = 1/dt realises the acceleration, so kv left
    unset is 1 / robot.period_s (Config fills it in; ControlLaw takes 1 / its own period for a bare LawConfig).
    form = "integrated_reference": theta_d, dtheta_d integrate from their own previous values (reset to the
    measured state at start and after a brake), and the PD tracks that reference.
    """

    form: str = "as_written"
    kp: float = 0.0  # [1/s^2]
    # [1/s]; None (unset): 1 / robot.period_s, the gain with which eq. 40 as written realises the acceleration
    kv: float | None = None

    def __post_init__(self) -> None:
        s = "law"
        _check_choice(s, "form", self.form, ("as_written", "integrated_reference"))
        _check_number(s, "kp", self.kp, 0.0)
        if self.kv is not None:
            _check_number(s, "kv", self.kv, 0.0)


@dataclass(frozen=True)
class BrakeConfig:
    """Braking to rest and holding (robot side, independent of the solver)."""

    kd: float = 20.0  # braking acceleration = -kd * dq [1/s]
    hold_kp: float = 400.0  # holding PD once at rest [1/s^2]
    hold_kv: float = 40.0  # [1/s]
    rest_speed: float = 0.01  # max |dq| counted as at rest [rad/s]

    def __post_init__(self) -> None:
        s = "brake"
        for name in ("kd", "hold_kp", "hold_kv", "rest_speed"):
            _check_number(s, name, getattr(self, name), 0.0, lo_open=True)


@dataclass(frozen=True)
class SafetyConfig:
    """The robot's own envelope (robot_side/safety.py), applied on every tick whatever the solver sent.

    FR3 facts (docs/fr3.md): tau_max 87/12 Nm, dtau/dt <= 1000 Nm/s = 1 Nm per 1 ms tick (libfranka),
    ddq_max 10 rad/s^2, dq_max 2.62-5.26 rad/s.
    """

    torque_rate_nm: float = 1.0  # max change of the commanded torque (gravity excluded) per tick [Nm]
    ddq_max: float = 10.0  # |reference acceleration| clamp per joint [rad/s^2] (FR3 ddq_max)
    # joint speeds are kept below this fraction of the FR3 dq_max (the torque-rate limit lets a joint overshoot its
    # speed bound by about 6 % under a full-acceleration command: tests/test_safety.py)
    dq_fraction: float = 0.9
    guard_margin_rad: float = 0.01  # the guard stops each joint this far inside its position limit (> 0) [rad]
    # The deceleration the guard plans with when it stops a joint [rad/s^2]; the envelope lowers it per joint to
    # what the torques give against gravity (robot_side/safety.py, "The torque state": 4.39 on the FR3's joint 2).
    guard_decel: float = 8.0
    # Reaction time the guard allows for at least [s]; the envelope plans with the longer of this and half the time
    # the torque-rate limit needs to build a braking torque (33.8 ms on the FR3, 25.4 on the UR5), plus the time
    # to unwind the torque held now (robot_side/safety.py, "The torque state").
    guard_lag_s: float = 0.02
    exit_brake_s: float = 5.0  # on an exception or a stop signal, brake to rest for at most this long [s]
    # The contact brake (robot_side/loop.py, docs/safety.md): when the plant reports a contact between the arm and
    # an obstacle of the world (the MuJoCo plant's contact counts; a plant without them, a real FR3, reports none),
    # the arm brakes to rest as on a watchdog brake, and follows commands again only once no such contact was seen
    # for contact_clear_ms of loop time (and robot.resume_after_commands valid commands came). false: contacts
    # are only counted.
    contact_brake: bool = True
    contact_clear_ms: float = 500.0
    # An obstacle placed closer than this to the arm's link spheres (the collision cost's, at the arm's current
    # configuration) is refused with the reason "inside_arm": added or moved over the live endpoint, or in the
    # scene file at start (against robot.start_q) [m].
    obstacle_margin_m: float = 0.01
    # The self-distance brake (robot_side/self_guard.py, docs/safety.md): after each tick the clearance between the
    # arm's own link spheres is taken where the arm would come to rest if it braked from the next tick on; below
    # self_margin_m (and falling) the arm brakes to rest and follows only commands that bring that rest clearer. The
    # spheres already cover what the plant collides (and, on an FR3, its meshes); the margin is for what the
    # prediction does not see: the path between the rest configurations checked, and a brake slower than
    # guard_decel after guard_lag_s. Against the hostile solver (lockstep, 2 s runs) the arm's actual clearance
    # went at most 0.5 mm inside the margin, so 1 cm leaves 9.5 mm for a real arm's model error (the same default
    # as obstacle_margin_m) [m]. false: no self-distance brake.
    self_brake: bool = True
    self_margin_m: float = 0.01

    def __post_init__(self) -> None:
        s = "safety"
        _check_number(s, "torque_rate_nm", self.torque_rate_nm, 0.0, 87.0, lo_open=True)
        _check_number(s, "ddq_max", self.ddq_max, 0.0, 1000.0, lo_open=True)
        _check_number(s, "dq_fraction", self.dq_fraction, 0.0, 1.0, lo_open=True)
        # no margin, no room for the guard's rounding and the plant's own: refused (issue 24 item 1)
        _check_number(s, "guard_margin_rad", self.guard_margin_rad, 0.0, 0.5, lo_open=True)
        _check_number(s, "guard_decel", self.guard_decel, 0.0, self.ddq_max, lo_open=True)
        _check_number(s, "guard_lag_s", self.guard_lag_s, 0.0, 1.0)
        _check_number(s, "exit_brake_s", self.exit_brake_s, 0.0, 60.0)
        _check_bool(s, "contact_brake", self.contact_brake)
        _check_number(s, "contact_clear_ms", self.contact_clear_ms, 0.0, 60_000.0, lo_open=True)
        _check_number(s, "obstacle_margin_m", self.obstacle_margin_m, 0.0, 0.5)
        _check_bool(s, "self_brake", self.self_brake)
        _check_number(s, "self_margin_m", self.self_margin_m, 0.0, 0.5, lo_open=True)


@dataclass(frozen=True)
class PlantConfig:
    """Joint dynamics of the simulated plant (not of the controller's model), and how its obstacles meet the arm."""

    # Each one number for every joint or a list of one per joint; unset (the default): the arm's own, which Config
    # fills in (its arm file's [plant], else its URDF's <dynamics>, else 0: shared.arm_file.plant_dynamics; the
    # FR3's damping is its URDF's 0.003, franka_description's)
    damping: float | tuple[float, ...] | None = None  # [Nm s/rad]
    armature: float | tuple[float, ...] | None = None  # [kg m^2]
    frictionloss: float | tuple[float, ...] | None = None  # [Nm]
    # A moving obstacle of the world that touches the arm in the MuJoCo plant stops where it touched (velocity 0,
    # counted world.stopped_at_contact; robot_side/loop.py). The plant's obstacles are mocap bodies, which push on
    # through the arm with unbounded force, past any joint limit and speed whatever the envelope does (docs/world.md,
    # "Contact"). false: they keep their motion.
    stop_obstacles_on_contact: bool = True

    def __post_init__(self) -> None:
        for name in ("damping", "armature", "frictionloss"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                object.__setattr__(self, name, _check_vector("plant", name, value, None, lo=0.0))
            elif value is not None:
                _check_number("plant", name, value, 0.0)
        _check_bool("plant", "stop_obstacles_on_contact", self.stop_obstacles_on_contact)


@dataclass(frozen=True)
class FrankaConfig:
    """A real FR3 through pylibfranka (``--plant franka``; docs/fr3.md for the real-time contract).

    The collision thresholds are set before torque control starts (libfranka: never inside the loop); above the
    upper ones the robot stops itself with a reflex. These defaults are libfranka's example values."""

    robot_ip: str = ""
    lower_torque_thresholds: tuple[float, ...] = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)  # [Nm]
    upper_torque_thresholds: tuple[float, ...] = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)  # [Nm]
    lower_force_thresholds: tuple[float, ...] = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)  # [N, N, N, Nm, Nm, Nm]
    upper_force_thresholds: tuple[float, ...] = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)
    realtime: str = "enforce"  # libfranka's RealtimeConfig: "enforce" (needs a real-time kernel) or "ignore"
    recover: bool = False  # run automatic error recovery before starting (clears a previous reflex)
    success_rate_warning: float = 0.95  # control_command_success_rate below this is counted and logged

    def __post_init__(self) -> None:
        s = "franka"
        if not isinstance(self.robot_ip, str):
            raise ConfigError("franka.robot_ip", self.robot_ip, "the robot's FCI address, e.g. '172.16.0.2'")
        for name, n in (("lower_torque_thresholds", NJ), ("upper_torque_thresholds", NJ),
                        ("lower_force_thresholds", 6), ("upper_force_thresholds", 6)):
            object.__setattr__(self, name, _check_vector(s, name, getattr(self, name), n, lo=0.0, lo_open=True))
        for lo, hi in (("lower_torque_thresholds", "upper_torque_thresholds"),
                       ("lower_force_thresholds", "upper_force_thresholds")):
            if any(a > b for a, b in zip(getattr(self, lo), getattr(self, hi), strict=True)):
                raise ConfigError(f"franka.{lo}", getattr(self, lo), f"each at most franka.{hi}")
        _check_choice(s, "realtime", self.realtime, ("enforce", "ignore"))
        _check_bool(s, "recover", self.recover)
        _check_number(s, "success_rate_warning", self.success_rate_warning, 0.0, 1.0)


@dataclass(frozen=True)
class Config:
    """The whole configuration."""

    model: ModelConfig = field(default_factory=ModelConfig)
    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    horizon: HorizonConfig = field(default_factory=HorizonConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    law: LawConfig = field(default_factory=LawConfig)
    brake: BrakeConfig = field(default_factory=BrakeConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    franka: FrankaConfig = field(default_factory=FrankaConfig)

    def __post_init__(self) -> None:
        dof = self.model.dof
        for section, name in (("mppi", "sigma"), ("mppi", "sigma_long"), ("mppi", "control_cost"),
                              ("robot", "start_q"), ("plant", "damping"), ("plant", "armature"),
                              ("plant", "frictionloss")):
            value = getattr(getattr(self, section), name)
            if section == "plant" and not isinstance(value, tuple):
                continue  # one number, or the arm's
            if len(value) != dof:
                raise ConfigError(f"{section}.{name}", value, f"a list of {dof} finite numbers, one per joint of "
                                  f"model.robot = {self.model.robot!r}")
        own = None
        for name in ("damping", "armature", "frictionloss"):  # unset: the arm's own, stated in the configuration
            if getattr(self.plant, name) is None:
                own = own or arms[self.model.robot].plant_dynamics()
                object.__setattr__(self, "plant", dataclasses.replace(self.plant, **{name: own[name]}))
        if self.law.kv is None:  # eq. 40 as written realises the reference acceleration only with kv * period = 1
            object.__setattr__(self, "law", dataclasses.replace(self.law, kv=1.0 / self.robot.period_s))
        self._check_start_q()
        check_law_stability(self.law, self.robot.period_s)

    def _check_start_q(self) -> None:
        """robot.start_q inside the model's joint limits: a start outside them would be a violation from tick 0."""
        lim = arms[self.model.robot].limits(self.model.limits)
        q = self.robot.start_q
        outside = [i for i, v in enumerate(q) if not lim.lower_rad[i] <= v <= lim.upper_rad[i]]
        if outside:
            i = outside[0]
            raise ConfigError("robot.start_q", q, f"a configuration inside the joint limits of model.limits = "
                              f"{self.model.limits!r} (joint {i + 1}: {q[i]} is outside [{lim.lower_rad[i]:.4f}, "
                              f"{lim.upper_rad[i]:.4f}] rad)")


def check_law_stability(law: LawConfig, dt: float) -> None:
    """Refuse gains with which eq. 39-40 drives the arm unstably, with the reason.

    As written, eq. 40 integrates from the measured state, so theta_d - theta = dtheta dt + ddtheta_d dt^2 / 2:
    kp multiplies the velocity, a positive feedback (each tick dtheta grows by the factor 1 + kp dt^2), so kp must
    be 0. With the integrated reference, the error e = theta_d - theta of the semi-implicit plant obeys
    [e, de]+ = [[1 - kp dt^2, dt (1 - kv dt)], [-kp dt, 1 - kv dt]] [e, de]; Jury's conditions for both roots
    inside the unit circle: 0 < kv dt < 2 and kp dt^2 < 4 - 2 kv dt (kp = 0 leaves a position drift, stable)."""
    if law.form == "as_written":
        if law.kp > 0:
            raise ConfigError("law.kp", law.kp, "0 with law.form = 'as_written': eq. 40 integrates from the "
                              "measured state, so kp multiplies dq dt, a positive velocity feedback (dq grows by "
                              f"1 + kp dt^2 = {1 + law.kp * dt * dt:.6g} per tick); a kp > 0 needs law.form = "
                              "'integrated_reference'")
        if not law.kv > 0:  # kp = 0 too: tau = h(q, dq) and the arm never follows a command
            raise ConfigError("law.kv", law.kv, f"a gain > 0 with law.form = 'as_written' (eq. 40 as written realises "
                              f"kv dt of the commanded acceleration: 1 / robot.period_s = {1 / dt:g} realises it "
                              "whole; 0 leaves tau = h(q, dq), and the arm never moves)")
        return
    if not 0 < law.kv * dt < 2:
        raise ConfigError("law.kv", law.kv, f"a gain with 0 < kv dt < 2 for law.form = 'integrated_reference' "
                          f"(dt = robot.period_s = {dt}: kv in (0, {2 / dt:g})); otherwise eq. 39's velocity loop "
                          "is unstable")
    if law.kp * dt * dt >= 4 - 2 * law.kv * dt:
        raise ConfigError("law.kp", law.kp, f"kp dt^2 < 4 - 2 kv dt, i.e. kp < {(4 - 2 * law.kv * dt) / dt / dt:g} "
                          f"with kv = {law.kv} and dt = {dt}; otherwise eq. 39's position loop is unstable")


# ----------------------------------------------------------------------------------------------------------------
# loading


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    """Instantiate dataclass ``cls`` from a (possibly partial) nested dict, naming unknown keys."""
    if not isinstance(data, dict):
        raise ConfigError(prefix or "config", data, "a table")
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(key, data[unknown[0]], known_keys(unknown[0], names, prefix))
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, f"{prefix}.{name}" if prefix else name)
        else:
            kwargs[name] = tuple(value) if isinstance(value, list) else value
    return cls(**kwargs)


def known_keys(name: str, names: Iterable[str], prefix: str = "") -> str:
    """What a misspelt key ``name`` should have been: the nearest known names (difflib's ratio >= 0.6, at most
    three, dotted under ``prefix``), or every known name when none is near."""
    names = sorted(names)
    near = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
    where = f" of [{prefix}]" if prefix else ""
    if near:
        return f"a known key{where}: did you mean {' or '.join(f'{prefix}.{n}' if prefix else n for n in near)}?"
    return f"a known key{where}: one of {names}"


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(dotted, value, "a field, not a table")
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``section.field=value`` (value in TOML syntax; a bare word is taken as a string)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or "." not in key:
        raise ConfigError("--set", text, "section.field=value, e.g. mppi.samples=256")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def read_toml(path: str | Path, flag: str) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file is a ConfigError naming ``flag``."""
    if Path(path).is_dir():
        raise ConfigError(flag, str(path), "a TOML file, not a directory")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(flag, str(path), "an existing TOML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(flag, str(path), f"a UTF-8 TOML file (byte {exc.start} is not UTF-8)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(flag, str(path), f"valid TOML ({exc})") from None
    except OSError as exc:
        raise ConfigError(flag, str(path), f"a readable TOML file ({exc.strerror or exc})") from None


def _with_arm_defaults(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` over the chosen arm's own defaults (ArmDescription.config_defaults: its per-joint vectors, start
    pose, the cost terms it has no model for), so that ``model.robot`` alone selects a working arm; what the file or
    an override sets wins. The FR3's defaults are the dataclasses'."""
    model = data.get("model")
    robot = model.get("robot") if isinstance(model, dict) else None
    arm_file = model.get("arm") if isinstance(model, dict) else None
    if isinstance(arm_file, str) and arm_file:  # the file's arm: registered, and model.robot its name
        name = register_arm_file(arm_file).name  # an invalid file: ArmFileError naming the file's field
        if robot is not None and robot != name:
            raise ConfigError("model.robot", robot, f"{name!r}, the name of model.arm's file {arm_file} (or leave "
                              "model.robot out)")
        data = _merge(data, {"model": {"robot": name}})
        robot = name
    if not isinstance(robot, str) or robot not in arms:
        return data  # an unknown robot is refused by ModelConfig, naming the field
    desc = arms[robot]
    if not desc.config_defaults and not desc.config_values:
        return data
    merged: dict[str, Any] = {}
    for text in desc.config_defaults:
        key, value = parse_override(text)
        _set_dotted(merged, key, value)
    for key, value in desc.config_values:
        _set_dotted(merged, key, value)
    return _merge(merged, data)


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``top``'s values over it, tables merged key by key."""
    out = dict(base)
    for key, value in top.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def load_config(path: str | Path | None = None, overrides: Iterable[str] = (),
                values: dict[str, Any] | None = None) -> Config:
    """Build the configuration from defaults, then a TOML file, then ``section.field=value`` overrides, then
    ``values`` (dotted keys, as set by specific command-line flags). Raises ConfigError on anything invalid."""
    data: dict[str, Any] = read_toml(path, "--config") if path is not None else {}
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(data, key, value)
    for key, value in (values or {}).items():
        if value is not None:
            _set_dotted(data, key, value)
    data = _with_arm_defaults(data)
    try:
        return _build(Config, data, "")
    except TypeError as exc:  # a wrongly typed table somewhere
        raise ConfigError("config", data, f"tables and values of the documented layout ({exc})") from exc

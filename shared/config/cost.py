"""[cost]: the cost terms of the rollouts (read by the solver side; paper eq. 28-37, and the terms that are not
in the paper)."""

from __future__ import annotations

from dataclasses import dataclass, field

from shared.config.checks import AUTO_OFF_ON, _check_bool, _check_choice, _check_number
from shared.errors import ConfigError

# cost.tracking.form (TrackingCost); the solver's CostParams.tracking_form is the index in this order
TRACKING_FORMS = ("eq28", "eq43", "eq41")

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
        _check_choice(s, "form", self.form, TRACKING_FORMS)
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

    Off by default (and in PAPER_SETTINGS): with it on, motions come slower (dev, lockstep: tests/test_goal_ik.py's
    FR3 goal reached in about 3.1 s instead of under 3 s; ten UR5 goals from 10 to 9 of 10 reached), one xArm 7 random
    goal of ten is missed (the goal-time IK's q* sits inside its hinge), and its CPU solve costs about 20 % more; the
    results pages' random goals have not been rerun with it on a GPU host (BENCHMARKS.md, "The self-distance term").
    ``cost.self_distance.enabled = true`` turns it on."""

    enabled: bool = False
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


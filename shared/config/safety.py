"""[brake], [safety], [plant] and [franka]: the robot's own envelope and what it drives (read by the robot side)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.config.checks import NJ, _check_bool, _check_choice, _check_number, _check_vector
from shared.errors import ConfigError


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
    # fills in (its arm file's [plant], else its URDF's <dynamics>, else 0: shared.arms.arm_file.plant_dynamics; the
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


"""[robot] and [law]: the robot process's 1 kHz loop and its control law eq. 39-40 (read by the robot side)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.config.checks import (_check_auth, _check_bool, _check_choice, _check_endpoint, _check_key_pair,
                                  _check_number, _check_vector)
from shared.errors import ConfigError
from shared.arms.fr3 import READY_Q

SCHEMES = ("auto", "wait", "pipelined", "latest")  # robot.scheme


@dataclass(frozen=True)
class RobotConfig:
    """The robot process: the 1 kHz loop."""

    endpoint: str = "tcp://127.0.0.1:5555"  # the solver's endpoint
    # Where the robot takes live goals (shared.goal_protocol), e.g. "tcp://*:5560"; "" = off.
    goal_endpoint: str = ""
    mode: str = "realtime"  # "realtime" (wall clock) or "lockstep" (sim time advances when the command arrives)
    period_s: float = 0.001  # control period [s]; the solver's mppi.dt1_s is the same (Config checks)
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

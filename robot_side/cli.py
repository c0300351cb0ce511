"""``simppi-robot``: the 1 kHz robot loop over the MuJoCo FR3 (a real FR3 adapter comes later)."""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading

import numpy as np

from shared.cli import EXIT_DATA_LOST, add_common_arguments, build_config, run_main, setup_logging, write_json
from shared.errors import ConfigError
from robot_side.summary_words import robot_short_summary
from shared.goals import FIG11_POSITION, FIG11_QUATERNION, Goal, GoalSchedule, load_goals


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="simppi-robot",
        description="The robot side: reads the plant, sends its state to the solver over ZeroMQ, applies the "
                    "returned acceleration with the paper's PD law (eq. 39-40, Pinocchio dynamics) at 1 kHz, "
                    "and counts latency, deadline misses and brakes.",
        epilog="Example: simppi-robot --endpoint tcp://solver-host:5555 --mode realtime --duration 10 "
               "--goal 0.65 0.1 0.65 0 1 0 0 --json robot.json")
    add_common_arguments(p)
    p.add_argument("--mode", choices=["realtime", "lockstep"], help="realtime (wall clock, default) or lockstep "
                   "(simulated time advances only when the command arrives)")
    p.add_argument("--duration", type=float, default=10.0, help="run length [s] (default 10)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--goal", type=float, nargs=7, metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"),
                   help="one goal pose: position [m] and quaternion (w, x, y, z); default the paper's Fig. 11 "
                        "target 0.65 0.1 0.65 0 1 0 0")
    g.add_argument("--goals", metavar="FILE", help="a timed goal sequence, TOML [[goal]] tables (t, position, "
                                                   "quaternion)")
    p.add_argument("--start-q", type=float, nargs="+", metavar="Q", help="start configuration [rad], one per joint "
                   "(default the arm's start pose; the FR3's ready pose 0 -pi/4 0 -3pi/4 0 pi/2 pi/4)")
    p.add_argument("--deadline-us", type=float, help="how long a tick waits for its command [us] (default 700)")
    p.add_argument("--plant", choices=["mujoco", "franka", "franka_sim"], default="mujoco",
                   help="mujoco (default): the simulated FR3; franka: a real FR3 through pylibfranka (pip install "
                        "'simppi[franka]', realtime mode, --robot-ip); franka_sim: the real-robot adapter against "
                        "the simulated FR3 (the libfranka contract checked, no arm needed)")
    p.add_argument("--robot-ip", help="the FR3's FCI address (franka.robot_ip) for --plant franka")
    p.add_argument("--read-only", action="store_true", help="with --plant franka: connect and stream the state to "
                   "the solver, never command a torque")
    p.add_argument("--recover", action="store_true", help="with --plant franka: run automatic error recovery first")
    p.add_argument("--trace", metavar="PATH", help="write a per-tick trace (state, command, errors, "
                   "manipulability, contacts) as .npz at exit")
    p.add_argument("--goal-endpoint", metavar="ENDPOINT", help="take live goals on this ZeroMQ endpoint (e.g. "
                   "tcp://*:5560; see simppi-goal); default robot.goal_endpoint, empty = off")
    p.add_argument("--scene", metavar="FILE", help="obstacles at start: a TOML file of [[obstacle]] tables (id, kind "
                   "sphere/box/capsule, position, quaternion, size fields, velocity; docs/world.md); default "
                   "robot.scene. Live requests (simppi-world) change the world as the arm moves")
    p.add_argument("--view", action="store_true", help="show the simulated arm, the goal and the obstacles in "
                   "MuJoCo's viewer (needs a display; in realtime mode the drawing can cost deadline misses, which "
                   "are counted)")
    p.add_argument("--record", metavar="PATH", help="record every tick (state, command, goal, errors, dt2, horizon, "
                   "RTT, solve time) as MCAP, which Foxglove opens; written by a separate process as the loop runs; "
                   "`simppi-report PATH` plots it")
    p.add_argument("--quiet", action="store_true", help="no progress line (one is shown, once a second of "
                   "simulated time, only when stderr is a terminal)")
    p.add_argument("--verbose", action="store_true", help="print every figure of the summary (round trips, "
                   "safety counters, dropped messages, contacts) instead of the few lines in words; --json has all")
    return p


class ProgressLine:
    """Where the run is, rewritten in place on a terminal once a second of plant time (RobotLoop.progress):
    plant time of the run's length, wall time, the goal in force and its errors.

    The loop only formats the line and hands it over; a thread of its own writes it. A terminal that does not take
    output (scrolled back, paused with Ctrl-S, a full pseudo-terminal buffer) blocks that thread's write, never the
    1 kHz loop: the loop's next line replaces one not yet written (the latest wins)."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.shown = False
        self._pending: str | None = None
        self._wake = threading.Condition()
        self._closed = False
        self._writer = threading.Thread(target=self._write_lines, name="simppi-progress", daemon=True)
        self._writer.start()

    def __call__(self, t_s: float, duration_s: float, wall_s: float, goal: int, pos_err_m: float,
                 ori_err_rad: float) -> None:
        line = (f"\rsimppi-robot: {t_s:.0f} of {duration_s:g} s (wall {wall_s:.0f} s), goal {goal}: "
                f"error {pos_err_m * 1e3:.1f} mm / {ori_err_rad:.3f} rad   ")
        with self._wake:  # held only to swap one reference: the writer never holds it while writing
            self._pending = line
            self._wake.notify()

    def _write_lines(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait()
                line, self._pending = self._pending, None
                closed = self._closed
            if line is not None:
                self.stream.write(line)
                self.stream.flush()
                self.shown = True
            if closed:
                return

    def end(self, timeout_s: float = 1.0) -> None:
        """The line done (the last one written): what follows starts on a line of its own. Waits at most
        ``timeout_s`` for a terminal that takes no output; the loop has ended by then."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._writer.join(timeout_s)
        if self.shown and not self._writer.is_alive():
            self.stream.write("\n")
            self.stream.flush()
            self.shown = False


def schedule_from_args(args: argparse.Namespace) -> GoalSchedule:
    if args.goals:
        return GoalSchedule(load_goals(args.goals))
    if args.goal:
        return GoalSchedule([Goal(0.0, tuple(args.goal[:3]), tuple(args.goal[3:]))])
    return GoalSchedule([Goal(0.0, FIG11_POSITION, FIG11_QUATERNION)])


def make_plant(args: argparse.Namespace, cfg, model, world_on: bool = False):
    """The plant of --plant; a bad combination fails here, before anything moves. ``world_on``: the MuJoCo plant
    simulates the world's obstacles (W_MAX mocap bodies)."""
    if args.read_only and args.plant == "mujoco":
        raise ConfigError("--read-only", True, "only with --plant franka or franka_sim")
    if args.plant == "mujoco":
        from robot_side.plants.mujoco_plant import MujocoPlant
        from shared.world import W_MAX

        return MujocoPlant(model, cfg.plant, cfg.robot.period_s, obstacle_slots=W_MAX if world_on else 0)
    from robot_side.plants.franka import FrankaPlant

    if cfg.model.robot != "fr3":
        raise ConfigError("--plant", args.plant, f"'mujoco' for model.robot = {cfg.model.robot!r} (the franka plants "
                          "drive an FR3)")
    if cfg.robot.period_s != 0.001:
        raise ConfigError("robot.period_s", cfg.robot.period_s, "0.001 with an FR3 (libfranka runs at 1 kHz)")
    if args.plant == "franka":
        if cfg.robot.mode != "realtime":
            raise ConfigError("robot.mode", cfg.robot.mode, "'realtime' with a real FR3 (the robot sets the clock)")
        return FrankaPlant(model, cfg.franka, cfg.safety.torque_rate_nm, read_only=args.read_only)
    from robot_side.plants import franka_sim

    franka = cfg.franka if cfg.franka.robot_ip else dataclasses.replace(cfg.franka, robot_ip="simulated")
    return FrankaPlant(model, franka, cfg.safety.torque_rate_nm, read_only=args.read_only, api=franka_sim)


# Exit status of simppi-robot (docs/safety.md, "Exit status").
EXIT_CLEAN = 0  # the run ended as asked: no joint-limit violation, no safety brake
EXIT_ABORTED = 1  # stopped early by SIGINT/SIGTERM or an exception (the data is still written)
EXIT_BAD_INPUT = 2  # a bad flag, setting or file: one line on stderr, nothing moved
EXIT_SAFETY = 3  # some joint passed its limit, or the envelope braked (watchdog, non-finite torque, contact, self)
# EXIT_DATA_LOST = 4 (shared.cli): an output (--json, --trace, --record) not written whole (a full disk, ...)
EXIT_NOT_SERVED = 5  # the solver never served this robot (unreachable, or it did not answer the first state)
MAX_DURATION_S = 1e6


def exit_status(summary: dict, lost: list[str] | None = None) -> int:
    """The exit status for a run's summary: a safety event first, then lost data (``lost``: the outputs that
    could not be written), then an early stop, else clean."""
    r = summary["robot"]
    if summary["joint_limit_violations"] or r["brake_events"] or r.get("contact_brakes") or r.get("self_brakes"):
        return EXIT_SAFETY
    if lost:
        return EXIT_DATA_LOST
    return EXIT_ABORTED if summary["aborted"] else EXIT_CLEAN


def check_goals(schedule: GoalSchedule, model, arm_name: str = "") -> list[int]:
    """Refuse goals farther than the live-goal cap (a unit or frame mistake); return the ids of goals the arm can
    never reach (flagged: beyond its reach bound, below the plane it stands on, or inside its first link; the arm
    moves towards them)."""
    from robot_side.safety import base_core, reach_bound, unreachable_reason
    from shared.goal_protocol import MAX_REACH_M

    reach, core = reach_bound(model), base_core(arm_name, model)
    beyond = []
    for i, g in enumerate(schedule.goals):
        p = np.asarray(g.position)
        if np.linalg.norm(p) > MAX_REACH_M:
            raise ConfigError(f"goal[{i}].position", list(g.position), f"a position within {MAX_REACH_M} m of the "
                              "base (metres, base frame)")
        why = unreachable_reason(p, reach, core)
        if why is not None:
            beyond.append(i)
            print(f"simppi-robot: warning: goal {i} at {list(g.position)} is {why}: it cannot be reached",
                  file=sys.stderr, flush=True)
    return beyond


def check_scene(world, clearance, start_q) -> None:
    """Refuse a scene whose obstacle lies inside the arm at ``robot.start_q`` (shared.arm_clearance: its link
    spheres, safety.obstacle_margin_m): a ConfigError naming the obstacle, before anything moves. ``clearance``
    None (an arm without link spheres) tests nothing."""
    if clearance is None:
        return
    from shared.world import WorldReject

    for i, ob in enumerate(world.obstacles()):
        try:
            clearance.check(ob, start_q, at="robot.start_q")
        except WorldReject as exc:
            raise ConfigError(f"obstacle[{i}].position", list(ob.position), exc.detail) from None


def print_verbose_summary(summary: dict) -> None:
    """Every figure of a run's summary (``--verbose``; the loopback's --verbose prints it too)."""
    r = summary["robot"]
    if summary["mode"] == "realtime":
        timing = (f"rtt p50 {r['rtt_us']['p50']:.0f} us p99 {r['rtt_us']['p99']:.0f} us max "
                  f"{r['rtt_us']['max']:.0f} us; deadline misses {r['deadline_misses']} (longest run "
                  f"{r['max_consecutive_misses']}), late commands {r['late_commands']}, overruns "
                  f"{r['tick_overruns']}, ")
    else:  # every tick waited for its own command: round trips and deadlines mean nothing here
        timing = "each waiting for its own command (lockstep: no timing figures), "
    print(f"simppi-robot: {summary['mode']} {summary['duration_s']:.3f} s, {r['ticks']} ticks; {timing}brakes "
          f"{r['brake_events']} (watchdog {r['watchdog_ms']:g} ms), contact brakes {r['contact_brakes']}, self brakes "
          f"{r['self_brakes']}, solver "
          f"restarts {r['solver_restarts']}, rejected {r['rejected']}", flush=True)
    sc = r["safety"]
    print(f"  safety: accel clamps {sc['accel_clamps']}, joint guard {sc['guard_ticks']}, velocity guard "
          f"{sc['velocity_guard_ticks']}, torque clamps {sc['torque_clamps']}, rate limited {sc['rate_limited']}, "
          f"non-finite {sc['non_finite']}; dropped: duplicate {r['duplicate_commands']}, foreign run "
          f"{r['foreign_run_commands']}, old solver {r['old_solver_commands']}, stale {r['stale_commands']}, "
          f"future {r['future_commands']}", flush=True)
    w = summary["world"]
    print(f"  contacts: self-contact ticks {summary['contact_ticks']}, arm-obstacle contact ticks "
          f"{summary['obstacle_contact_ticks']} (most at once {summary['max_obstacle_contacts']}); world: "
          f"{w['count']} obstacles, revision {w['rev']}, stopped at contact {w['stopped_at_contact']}", flush=True)
    for i, g in enumerate(summary["goals"]):
        t = g["convergence_time_s"]
        err = (f", final error {g['final_pos_err_m'] * 1e3:.3f} mm / {g['final_ori_err_rad']:.4f} rad"
               if g["final_pos_err_m"] is not None else ", never active")
        word = ("reached" if g["converged"] else "not reached" + (  # reached: settled (the dwell), docs/glossary.md
            f" (in the band for the last {g['settled_for_s']:.3f} s only)" if g.get("settled_for_s") is not None
            else ""))
        print(f"  goal {g.get('id', i)}: {word}" + (f" in {t:.3f} s" if t is not None else "") + err
              + ("" if i else " (reached: within {pos_m:g} m / {ori_rad:g} rad for >= {dwell_s:g} s up to the goal's "
                    "end)".format(**summary["reached_band"])), flush=True)


def _write_outputs(args, loop, summary: dict, recorder) -> list[str]:
    """--record, --json and --trace, each on its own: one that fails (a full disk) never costs another. --json and
    --trace are written whole (a temporary file renamed) or not at all; a recording cut short stays readable up to
    what was written, and the JSON's ``outputs_lost`` says so. Returns one line per output lost, each also printed
    on stderr."""
    from shared.cli import write_atomic

    lost = []

    def attempt(flag: str, path: str, write, what: str = "") -> None:
        try:
            write()
        except Exception as exc:  # OSError (ENOSPC, EFBIG, EIO), RecordingError: reported, the others still written
            lost.append(f"{flag} {path}: {type(exc).__name__}: {exc}")
            print(f"simppi-robot: error: {flag} {path} was not written whole: {exc}", file=sys.stderr, flush=True)
            return
        if what:  # every file written is named
            print(f"simppi-robot: wrote {what} to {path}", flush=True)

    if recorder is not None:  # first: the JSON then says whether the recording is whole
        def record() -> None:
            stats = recorder.close(summary)
            print(f"simppi-robot: recorded {stats.pushed} ticks to {args.record} ({stats.dropped} dropped: "
                  "the writer fell a whole ring behind)" if stats.dropped else
                  f"simppi-robot: recorded {stats.pushed} ticks to {args.record}", flush=True)

        attempt("--record", args.record, record)
    summary["outputs_lost"] = list(lost)  # what was lost before the JSON (the recording)
    if args.json:
        attempt("--json", args.json, lambda: write_json(args.json, summary), "the summary")
    if args.trace:
        attempt("--trace", args.trace,
                lambda: write_atomic(args.trace, lambda fh: np.savez_compressed(fh, **loop.trace)),
                "the per-tick trace")
    return lost


def main(argv: list[str] | None = None) -> int:
    import math

    from shared.cli import check_writable

    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_DURATION_S):
        raise ConfigError("--duration", args.duration, f"a finite duration in (0, {MAX_DURATION_S:g}] [s]")
    cfg = build_config(args, {"robot.endpoint": args.endpoint, "robot.mode": args.mode,
                              "robot.start_q": args.start_q, "robot.goal_endpoint": args.goal_endpoint,
                              "robot.deadline_us": args.deadline_us, "franka.robot_ip": args.robot_ip,
                              "robot.scene": args.scene,
                              "franka.recover": True if args.recover else None})
    for flag, path in (("--json", args.json), ("--trace", args.trace), ("--record", args.record)):
        check_writable(path, flag)  # before anything moves: a bad path never loses a run
    schedule = schedule_from_args(args)

    from robot_side.link import open_link
    from shared.unix_link import is_unix
    from robot_side.loop import RobotLoop, SolverTimeout
    from shared.arms import build_arm
    from shared.world import World, load_scene

    from shared.arm_clearance import ArmClearance

    world = World(load_scene(cfg.robot.scene) if cfg.robot.scene else ())  # a bad scene fails here
    model = build_arm(cfg.model)
    world_on = bool(cfg.robot.scene or cfg.robot.goal_endpoint)
    clearance = ArmClearance.from_config(cfg) if world_on else None
    check_scene(world, clearance, cfg.robot.start_q)  # an obstacle inside the start pose fails here
    beyond_reach = check_goals(schedule, model, cfg.model.robot)
    plant = make_plant(args, cfg, model, world_on=world_on)
    goal_server = None
    if cfg.robot.goal_endpoint:  # a bad endpoint or key fails here, before anything moves
        from robot_side.goal_server import GoalServer
        from robot_side.safety import base_core, reach_bound

        goal_server = GoalServer.from_config(cfg.robot, schedule, reach=reach_bound(model), world=world,
                                             core=base_core(cfg.model.robot, model), clearance=clearance)
        print(f"simppi-robot: live goals on {goal_server.endpoint}" +
              (" (CURVE)" if goal_server.curve else ""), flush=True)
    from shared.keystore import robot_link_curve, warn_plain

    unix = is_unix(cfg.robot.endpoint)  # unix://: no CURVE, the kernel checks who may connect (shared.unix_link)
    try:  # a missing or bad key fails here (after every input's own check), before anything moves
        curve = robot_link_curve(cfg.robot) if not unix else None
    except BaseException:
        if goal_server is not None:
            goal_server.close()
        raise
    link = open_link(cfg.robot.endpoint, cfg.server.max_message_bytes, curve=curve,
                     wait_spin_us=cfg.robot.wait_spin_us, dof=cfg.model.dof, open_to_all=cfg.robot.auth == "none")
    if curve is None and (not unix or cfg.robot.auth == "none"):
        warn_plain("solver link", "robot.auth", cfg.robot.endpoint)
    view = None
    if args.view:
        from robot_side.viewer import LiveView

        view = LiveView(plant)  # fails here, before anything moves, without a display
    recorder = None
    if args.record:
        from robot_side.recording import Recorder

        recorder = Recorder(args.record, metadata={"mode": cfg.robot.mode, "plant": args.plant,
                                                    "endpoint": cfg.robot.endpoint, "duration_s": args.duration,
                                                    "period_s": cfg.robot.period_s, "robot": cfg.model.robot,
                                                    **({"arm_file": cfg.model.arm} if cfg.model.arm else {})},
                            arm=cfg.model.robot, limits=cfg.model.limits, arm_file=cfg.model.arm)
    from robot_side.host import apply_host_settings

    host = apply_host_settings(cfg.robot)  # before anything moves: a refused setting fails the run here
    if host:
        print(f"simppi-robot: host settings {host}", flush=True)
    loop = RobotLoop(cfg, model, plant, link, schedule, trace=bool(args.trace), recorder=recorder, view=view,
                     goal_server=goal_server, world=world)
    signal.signal(signal.SIGINT, lambda *_: loop.stop())
    signal.signal(signal.SIGTERM, lambda *_: loop.stop())
    progress = ProgressLine(sys.stderr) if not args.quiet and sys.stderr.isatty() else None
    loop.progress = progress
    error: BaseException | None = None
    try:
        summary = loop.run(args.duration)
    except BaseException as exc:  # the loop has braked to rest; keep its summary and trace, then fail loudly
        error = exc
        summary = loop.summary()
    finally:
        if progress is not None:
            progress.end()
    summary["goals_beyond_reach"] = beyond_reach
    try:  # each output on its own: one failing never costs the others
        link.close()
        if hasattr(plant, "stop"):  # a real FR3: end the torque loop (the arm has braked to rest by now)
            plant.stop()
            summary["plant"] = plant.summary()  # with how the motion ended
        if goal_server is not None:
            goal_server.close()
        if view is not None:
            view.close()
    finally:
        lost = _write_outputs(args, loop, summary, recorder)
    if isinstance(error, SolverTimeout):  # not served: its own status, not bad input's
        print(f"simppi-robot: error: not served: {error} (exit status {EXIT_NOT_SERVED})", file=sys.stderr,
              flush=True)
        return EXIT_NOT_SERVED
    if error is not None:  # a SimppiError becomes one line and exit 2 (run_main); anything else a traceback
        raise error
    r = summary["robot"]
    if args.verbose:
        print_verbose_summary(summary)
    else:
        print(robot_short_summary(summary), flush=True)
    status = exit_status(summary, lost)
    if lost:
        print(f"simppi-robot: data lost: {len(lost)} output(s) not written whole (exit status {EXIT_DATA_LOST} "
              f"unless a safety event's {EXIT_SAFETY})", file=sys.stderr, flush=True)
    if status == EXIT_SAFETY:
        print(f"simppi-robot: safety: {summary['joint_limit_violations']} ticks past a joint limit, "
              f"{r['brake_events']} safety brakes, {r['contact_brakes']} contact brakes, {r['self_brakes']} self "
              f"brakes (exit status {EXIT_SAFETY})",
              file=sys.stderr, flush=True)
    if summary["aborted"]:
        print(f"simppi-robot: aborted: {summary['aborted']}", file=sys.stderr, flush=True)
    return status


def entry() -> None:
    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()

"""``simppi-solver``: the GPU (or CPU) single-instance MPPI solver process."""

from __future__ import annotations

import argparse
import signal
import sys
import time

from shared.arms import build_arm
from shared.cli import EXIT_DATA_LOST, add_common_arguments, build_config, run_main, setup_logging, write_json
from shared.errors import ConfigError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="simppi-solver",
        description="Single-instance MPPI solver (paper Algorithm 2 in NVIDIA Warp). Binds a ZeroMQ ROUTER "
                    "socket, answers each robot state with the optimal joint acceleration, and prints its "
                    "statistics on SIGINT/SIGTERM.",
        epilog="Example: simppi-solver --endpoint tcp://*:5555 --device cuda:0 --json solver.json")
    add_common_arguments(p)
    p.add_argument("--device", help="Warp device: auto (default; cuda:0 if present), cpu, cuda, cuda:N")
    p.add_argument("--samples", type=int, help="N rollouts (default 128)")
    p.add_argument("--steps", type=int, help="K prediction steps (default 64)")
    p.add_argument("--method", help="sampling: single_instance (default, the paper's), or the baselines "
                   "conventional (Algorithm 1) and spline (2 knots)")
    p.add_argument("--budget-us", type=float, help="solve-time budget [us]; longer solves are counted")
    p.add_argument("--robots", type=int, help="robots served at once, each its own session, the states of a turn "
                   "solved as one batch (server.robots; default 1; docs/fleet.md)")
    p.add_argument("--dump", metavar="PATH", help="diagnostics: one JSON line per solve with the per-term cost "
                   "totals of the best sample and weight-averaged (slows every solve)")
    p.add_argument("--dump-every", type=int, default=1, metavar="N", help="dump every N-th solve (default 1)")
    p.add_argument("--verbose", action="store_true", help="print every figure of the summary at the end (ESS, "
                   "stale and dropped states, sessions, injected faults) instead of the few lines in words")
    return p


def short_summary(summary: dict, device: str) -> str:
    """The solver's default summary in words: how many solves, how long they took, what went wrong if anything
    (``--verbose``: every figure; the terms: docs/glossary.md)."""
    s, n = summary["solve_us"], summary["solves"]
    line = f"simppi-solver: {n} solves on {device}, solve time p50 {s['p50'] / 1e3:.2f} ms, p99 {s['p99'] / 1e3:.2f} ms"
    if summary["over_budget"]:  # server.budget_us: a CPU solve is several ticks long, which the robot expects
        line += (f"; {summary['over_budget']} of them over server.budget_us = {summary['budget_us']:g} us"
                 + (" (as expected of a CPU solver: the robot's command schemes allow for it, docs/realtime.md)"
                    if device == "cpu" else ""))
    wrong = [f"{k} {one if k == 1 else many}" for k, one, many in (
        (summary["rejected"], "rejected message", "rejected messages"),
        (summary["send_failed"], "reply not sent", "replies not sent"),
        (summary.get("curve_refused", 0), "client refused in the CURVE handshake",
         "clients refused in the CURVE handshake"),
        (summary.get("foreign_client_dropped", 0), "state of another client dropped",
         "states of another client dropped"),
        (summary.get("flood_warnings", 0), "flood warning", "flood warnings"),
        (summary["injected_drops"] + summary["injected_delays"], "injected fault (server.inject_*)",
         "injected faults (server.inject_*)")) if k]
    if summary.get("dump_error"):
        wrong.append(f"the dump stopped: {summary['dump_error']}")
    return "\n".join([line, "  " + ("went wrong: " + "; ".join(wrong) if wrong else
                                    "nothing went wrong: no rejected message, every reply sent"),
                       "  (every figure: --verbose; the terms: docs/glossary.md)"])


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    cfg = build_config(args, {"server.endpoint": args.endpoint, "server.device": args.device,
                              "mppi.samples": args.samples, "mppi.steps": args.steps, "mppi.method": args.method,
                              "server.budget_us": args.budget_us, "server.robots": args.robots})
    from shared.cli import check_writable

    for flag, path in (("--json", args.json), ("--dump", args.dump)):
        check_writable(path, flag)  # before the warm-up solve: a bad path never loses a run
    # Heavy imports after the configuration is known to be valid: a bad flag fails fast.
    from shared.geometry import rotation_from_quat_wxyz
    from shared.goals import fig11_goal
    from solver_side.fleet import FleetPlanner
    from solver_side.fleet_server import FleetServer
    from solver_side.device import resolve_device
    from solver_side.planner import Planner
    from solver_side.server import SolverServer

    device = resolve_device(cfg.server.device)
    # what the next minute is spent on, on stderr (stdout's first line stays "ready on ..." for the scripts)
    print(f"simppi-solver: preparing the kernels on {device} (the first run on a machine compiles them, a minute "
          "or more; later runs load them from Warp's kernel cache)", file=sys.stderr, flush=True)
    t_prep = time.monotonic()
    model = build_arm(cfg.model)
    goal = fig11_goal()  # warm-up solve: compiles (or loads) the kernels before the socket opens
    warm_up = (cfg.robot.start_q, [0.0] * model.dof, goal.position, rotation_from_quat_wxyz(goal.quaternion))
    robots = cfg.server.robots
    fleet = None
    if robots > 1:  # the batched solve of M robots (solver_side/fleet.py)
        fleet = FleetPlanner(cfg, model.kinematic_chain(), robots, device)
        planner = fleet.planners[0]
        fleet.solve({r: warm_up for r in range(robots)})
        for r in range(robots):
            fleet.reset(r)
    else:
        planner = Planner(cfg, model.kinematic_chain(), device)
        planner.solve(*warm_up)
        planner.reset()
    print(f"simppi-solver: kernels ready in {time.monotonic() - t_prep:.1f} s", file=sys.stderr, flush=True)
    if args.dump_every < 1:
        raise ConfigError("--dump-every", args.dump_every, "an integer >= 1")
    try:
        dump = open(args.dump, "w", buffering=1) if args.dump else None
    except OSError as exc:
        raise ConfigError("--dump", args.dump, f"a path this process can write ({exc.strerror or exc})") from None
    try:
        server = SolverServer(cfg, planner, dump=dump, dump_every=args.dump_every) if fleet is None else \
            FleetServer(cfg, fleet, dump=dump, dump_every=args.dump_every)
    except BaseException:
        if dump is not None:
            dump.close()
        raise
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    print(f"simppi-solver: ready on {server.endpoint} (device {device}, {planner.precision}, {cfg.mppi.method}, "
          f"N={cfg.mppi.samples}, K={cfg.mppi.steps}, {robots} robot{'s' if robots > 1 else ''}, graph "
          f"{'on' if planner.uses_graph else 'off'}, CURVE {'on' if server.auth is not None else 'off'})", flush=True)
    lost = []
    try:
        server.serve()
    finally:
        summary = server.summary()
        server.close()
        if dump is not None:
            try:
                dump.close()
            except OSError as exc:  # its last lines could not be flushed
                summary["dump_error"] = summary["dump_error"] or f"{type(exc).__name__}: {exc}"
        if summary["dump_error"]:
            lost.append(f"--dump {args.dump}: {summary['dump_error']} after {summary['dump_lines']} lines")
        try:  # on its own: a failed dump never costs the summary, nor the summary the dump
            write_json(args.json, {"solver": summary})
            wrote = [f"the summary to {args.json}"] if args.json else []
        except OSError as exc:
            lost.append(f"--json {args.json}: {type(exc).__name__}: {exc}")
            wrote = []
        if args.dump and not summary["dump_error"]:
            wrote.append(f"{summary['dump_lines']} diagnostics lines to {args.dump}")
        s = summary["solve_us"]
        if not args.verbose:
            print(short_summary(summary, device), flush=True)
        else:
            print(f"simppi-solver: {summary['solves']} solves on {device}, solve p50 {s['p50']:.0f} us, "
                  f"p99 {s['p99']:.0f} us, max {s['max']:.0f} us; ESS p5 {summary['ess']['p5']:.2f} p50 "
                  f"{summary['ess']['p50']:.2f}; stale dropped {summary['stale_dropped']}, "
                  f"rejected {summary['rejected']}, over budget {summary['over_budget']}, "
                  f"send failed {summary['send_failed']}; sessions {summary['sessions']}, dropped old run "
                  f"{summary['old_run_dropped']} duplicate {summary['duplicate_dropped']} out of order "
                  f"{summary['out_of_order_dropped']}; injected drops {summary['injected_drops']} delays "
                  f"{summary['injected_delays']}", flush=True)
    for line in wrote:
        print(f"simppi-solver: wrote {line}", flush=True)
    for line in lost:
        print(f"simppi-solver: error: data lost: {line}", file=sys.stderr, flush=True)
    return EXIT_DATA_LOST if lost else 0


def entry() -> None:
    sys.exit(run_main(main))


def keygen_main(argv: list[str] | None = None) -> int:
    """``simppi-keygen DIR NAME...``: one CURVE key pair per name (NAME.key public, NAME.key_secret secret)."""
    p = argparse.ArgumentParser(prog="simppi-keygen", description="Generate ZeroMQ CURVE key pairs for the "
                                "solver and the robots (docs/auth.md).",
                                epilog="Example: simppi-keygen keys solver robot1")
    p.add_argument("directory", help="where to write the key files (created if missing)")
    p.add_argument("names", nargs="+", metavar="NAME", help="one key pair per name, e.g. solver robot1")
    p.add_argument("--force", action="store_true", help="overwrite existing key files (default: refuse)")
    args = p.parse_args(argv)

    def run(_argv) -> int:
        from shared.protocol import generate_key_pair

        for name in args.names:
            public, secret = generate_key_pair(args.directory, name, force=args.force)
            print(f"simppi-keygen: {public} (public), {secret} (secret, mode 0600)")
        return 0

    return run_main(run)


def keygen_entry() -> None:
    sys.exit(keygen_main())


if __name__ == "__main__":
    entry()

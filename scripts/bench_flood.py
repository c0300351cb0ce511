#!/usr/bin/env python3
"""Legitimate answers per second with and without a flood from another client, in one run (issue 13).

    python scripts/bench_flood.py --json flood.json [--flood-s 4] [--set server.read_budget=...]

A real ``simppi-solver`` process (Warp on the CPU unless ``--device``) on 127.0.0.1. One legitimate client (a
DEALER, like the robot's link) sends a state, waits for its answer, and sends the next one, for ``--quiet-s``
seconds; then a second process floods the solver from another connection for ``--flood-s`` seconds while the
legitimate client goes on. The flood (``--flood``) is ``garbage`` (random bytes), ``states`` (valid-looking states,
a new run id on each, as a session takeover attempt would send) or ``mixed`` (half each, the default). Printed:
answers per second without and with the flood and their ratio (issue 13's target: >= 95 %), the flood's rate, the
solver's counters and its resident memory before and after the flood.

The solver runs in plain mode (``server.auth = "none"``): that is where a flood reaches the server's read path.
With CURVE (the default) a client without a listed key is refused at the handshake and none of its messages is read.

``--unbounded`` runs the same twice more with reading unbounded (``server.read_budget`` and
``server.client_decodes`` at 2^20, about the old drain-everything behaviour), for comparison.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from shared.protocol import StateMsg, decode, encode_state  # noqa: E402
from shared.arms.fr3 import READY_Q  # noqa: E402


def _state(seq: int, run: int) -> bytes:
    return encode_state(StateMsg(seq=seq, t_send_ns=time.monotonic_ns(), q=READY_Q, dq=np.zeros(7),
                                 goal_pos=[0.65, 0.1, 0.65], goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0, run=run))


def flood(endpoint: str, kind: str, seconds: float, sent, niceness: int = 0) -> None:
    """The flooding client: as fast as ZeroMQ takes it, for ``seconds``."""
    import zmq

    if niceness:
        os.nice(niceness)
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.SNDHWM, 100_000)
    s.connect(endpoint)
    rng = np.random.default_rng(1)
    garbage = [bytes(rng.integers(0, 256, int(rng.integers(1, 900)), dtype=np.uint8)) for _ in range(256)]
    states = [_state(int(k), int(rng.integers(0, 2**62))) for k in range(256)]
    mixed = [m for pair in zip(garbage, states, strict=True) for m in pair]
    pool = {"garbage": garbage, "states": states, "mixed": mixed}[kind]
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        for m in pool[:64]:
            try:
                s.send(m, zmq.NOBLOCK)
                n += 1
            except zmq.Again:
                time.sleep(0)
        pool = pool[64:] + pool[:64]
    sent.value = n
    s.close()
    ctx.term()


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def legit_phase(sock, seconds: float, seq0: int, run: int) -> tuple[int, int, int]:
    """Closed loop for ``seconds``: (answers, states sent, next seq)."""
    import zmq

    answers, sent, seq, end = 0, 0, seq0, time.monotonic() + seconds
    while time.monotonic() < end:
        sock.send(_state(seq, run))
        sent += 1
        wait_end = time.monotonic() + 0.5
        while time.monotonic() < wait_end:
            if sock.poll(max(1, int((wait_end - time.monotonic()) * 1e3))):
                got = decode(sock.recv(), "command")
                if got.message is not None and got.message.seq == seq:
                    answers += 1
                    break
        seq += 1
        while sock.poll(0, zmq.POLLIN):  # late answers to earlier states
            sock.recv()
    return answers, sent, seq


def one_run(args, sets: list[str]) -> dict:
    import zmq

    from tests.conftest import free_tcp_port

    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    json_path = Path(args.workdir) / f"solver_{os.getpid()}_{time.monotonic_ns()}.json"
    cmd = [sys.executable, "-m", "solver_side.cli", "--device", args.device, "--endpoint", endpoint, "--json",
           str(json_path), "--log-level", "ERROR"] + [x for o in ['server.auth="none"', *sets] for x in ("--set", o)]
    solver = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        line = solver.stdout.readline()
        if "ready on" not in line:
            raise SystemExit(f"bench_flood: the solver did not start: {line}")
        ctx = zmq.Context()
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(endpoint)
        run = 12345
        legit_phase(sock, 1.0, 0, run)  # warm-up
        quiet, quiet_sent, seq = legit_phase(sock, args.quiet_s, 10_000, run)
        rss_before = rss_kib(solver.pid)
        sent = mp.Value("q", 0)
        flooder = mp.Process(target=flood, args=(endpoint, args.flood, args.flood_s, sent, args.flood_nice))
        flooder.start()
        time.sleep(0.05)
        loud, loud_sent, seq = legit_phase(sock, args.flood_s - 0.1, seq, run)
        rss_during = rss_kib(solver.pid)
        flooder.join(30)
        after, _, _ = legit_phase(sock, 1.0, seq, run)
        sock.close()
        ctx.term()
    finally:
        solver.terminate()
        solver.communicate(timeout=60)
    summary = json.loads(json_path.read_text())["solver"]
    json_path.unlink()
    quiet_rate, loud_rate = quiet / args.quiet_s, loud / (args.flood_s - 0.1)
    return {"sets": sets, "quiet_answers_per_s": round(quiet_rate, 1), "flood_answers_per_s": round(loud_rate, 1),
            "ratio": round(loud_rate / quiet_rate, 4) if quiet_rate else None,
            "answers_quiet": quiet, "answers_flood": loud, "states_sent_flood": loud_sent,
            "answers_in_1_s_after": after,
            "flood_messages": int(sent.value), "flood_rate_per_s": round(sent.value / args.flood_s),
            "solver_rss_kib_before": rss_before, "solver_rss_kib_during": rss_during,
            "solver": {k: summary[k] for k in ("solves", "rejected", "flood_dropped", "foreign_client_dropped",
                                               "budget_exhausted", "takeovers", "sessions", "clients",
                                               "clients_forgotten", "stale_dropped") if k in summary},
            "solve_us": summary["solve_us"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--flood", choices=["garbage", "states", "mixed"], default="mixed")
    p.add_argument("--quiet-s", type=float, default=4.0)
    p.add_argument("--flood-s", type=float, default=4.0)
    p.add_argument("--flood-nice", type=int, default=0, help="run the flooding process at this niceness (on a "
                   "machine with fewer cores than processes, to separate the solver's receiving from the CPU the "
                   "flooder itself takes; default 0)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--unbounded", action="store_true", help="also run with reading unbounded, for comparison")
    p.add_argument("--workdir", default="/tmp")
    p.add_argument("--json", metavar="PATH")
    a = p.parse_args(argv)
    if not (0.5 <= a.quiet_s <= 600 and 0.5 <= a.flood_s <= 600):
        print("error: --quiet-s and --flood-s must be in [0.5, 600] s", file=sys.stderr)
        return 2
    load = os.getloadavg()
    runs = [one_run(a, a.sets)]
    if a.unbounded:
        runs.append(one_run(a, a.sets + ["server.read_budget=1048576", "server.client_decodes=1048576"]))
    print(f"bench_flood: load average at start {load[0]:.2f} (1 min), at end {os.getloadavg()[0]:.2f}; "
          f"{os.cpu_count()} CPUs", flush=True)
    for r in runs:
        print(f"bench_flood ({a.flood} flood at nice {a.flood_nice}, {a.device}; {' '.join(r['sets']) or 'defaults'}): "
              f"{r['quiet_answers_per_s']} answers/s without, {r['flood_answers_per_s']} with the flood "
              f"({r['flood_rate_per_s']} msg/s, {r['flood_messages']} messages): ratio {r['ratio']}; "
              f"{r['answers_in_1_s_after']} answers in the 1 s after; solver RSS {r['solver_rss_kib_before']} -> "
              f"{r['solver_rss_kib_during']} KiB; {r['solver']}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"flood": a.flood, "flood_nice": a.flood_nice, "device": a.device,
                                             "load_1min_start": load[0],
                                             "load_1min_end": os.getloadavg()[0], "runs": runs}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Fuzz both decoders and both sockets: no crash, every message accepted or counted as a reject.

    python scripts/fuzz_protocol.py --count 100000 --json fuzz.json

Four targets, ``--count`` messages each, drawn from one seeded generator (``--seed``): mutated valid messages
(a field replaced by anything: wrong types, NaN/inf, huge or negative integers, wrong lengths, nested values),
fields added or removed, valid encodings with bytes flipped, cut or appended, random msgpack values, random bytes,
oversized messages, and a share of valid ones.

1. ``decode(..., "state")`` and 2. ``decode(..., "command")`` directly: each result must be a valid message (finite
   float64 arrays of the right shape, unit quaternion) or a reject with a reason; accepted + rejected == count.
3. The solver's socket: a real ``SolverServer`` (Warp on the CPU) on 127.0.0.1, fed by a DEALER, some messages in
   several frames. Every message must end up counted: rejected, solved, dropped as stale, or dropped as old run,
   duplicate or out of order.
4. The robot's socket: a real ``SolverLink`` fed by a ROUTER with command-shaped fuzz (some multi-frame):
   received + rejected == sent.

Exit code 0 when every check holds, 1 otherwise. Messages stay under the sockets' 64 KiB MAXMSGSIZE (ZeroMQ would
drop such a peer before the decoder sees anything); the decoders' own cap (1 KiB) is fuzzed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from shared.protocol import CommandMsg, RejectCounter, StateMsg, decode, encode_command, encode_state

ODD_VALUES = [None, True, False, 0, -1, 1, 2**63 - 1, 2**63, 2**64 - 1, -2**63, 1.5, -0.0, math.nan, math.inf,
              -math.inf, 1e308, "", "x" * 80, b"\x00", [], {}, [1.0] * 7, [math.nan] * 7, [0.0] * 6, [0.0] * 8,
              [[0.0]] * 7, ["a"] * 7, [True] * 7, {"a": 1}, [0.0, 1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0],
              # version 6's float vectors are float64 bin: right and wrong lengths, NaN, inf, a cut value
              bytes(56), bytes(48), bytes(64), bytes(55), bytes(24), bytes(32), bytes(48),
              np.full(7, math.nan).tobytes(), np.full(7, math.inf).tobytes(), np.array([0.0, 1.0, 0.0, 0.0]).tobytes(),
              np.array([2.0, 0.0, 0.0, 0.0]).tobytes(), np.full(6, 1e308).tobytes()]


class Fuzzer:
    """Draws fuzz messages for one kind ("state" or "command")."""

    def __init__(self, kind: str, rng: np.random.Generator) -> None:
        self.kind, self.rng = kind, rng

    def valid(self) -> bytes:
        r = self.rng
        seq = int(r.integers(0, 2**40))
        if self.kind == "state":
            quat = r.normal(size=4)
            return encode_state(StateMsg(seq=seq, t_send_ns=int(r.integers(0, 2**62)), q=r.normal(size=7),
                                         dq=r.normal(size=7), goal_pos=r.normal(size=3),
                                         goal_quat=quat / np.linalg.norm(quat), goal_id=int(r.integers(0, 9)),
                                         run=int(r.integers(0, 2**62))))
        return encode_command(CommandMsg(seq=seq, ddq=r.normal(size=7), t_recv_ns=1, t_send_ns=2, solve_us=5.0,
                                         horizon_s=0.1, dt2_s=0.001, status=int(r.integers(0, 8)),
                                         run=int(r.integers(0, 2**62)), solver_run=int(r.integers(0, 2**62))))

    def value(self, depth: int = 0):
        r = self.rng
        pick = int(r.integers(0, 10 if depth < 3 else 7))
        if pick < 3:
            return ODD_VALUES[int(r.integers(0, len(ODD_VALUES)))]
        if pick == 3:
            return float(r.normal() * 10.0 ** int(r.integers(-5, 300)))
        if pick == 4:
            return int(r.integers(-2**62, 2**62))
        if pick == 5:
            return "".join(chr(int(c)) for c in r.integers(32, 0x2FF, int(r.integers(0, 30))))
        if pick == 6:
            return bytes(r.integers(0, 256, int(r.integers(0, 20)), dtype=np.uint8))
        if pick < 9:
            return [self.value(depth + 1) for _ in range(int(r.integers(0, 12)))]
        return {str(self.value(depth + 1))[:10]: self.value(depth + 1) for _ in range(int(r.integers(0, 6)))}

    def draw(self) -> bytes:
        r = self.rng
        kind = int(r.integers(0, 10))
        base = self.valid()
        if kind == 0:
            return base
        if kind in (1, 2, 3):  # one field replaced, or two
            m = msgpack.unpackb(base)
            for _ in range(1 + (kind == 3)):
                m[list(m)[int(r.integers(0, len(m)))]] = self.value()
            return msgpack.packb(m)
        if kind == 4:  # a field removed or one added
            m = msgpack.unpackb(base)
            if r.random() < 0.5:
                del m[list(m)[int(r.integers(0, len(m)))]]
            else:
                m[str(self.value())[:12]] = self.value()
            return msgpack.packb(m)
        if kind in (5, 6):  # bytes flipped, cut or appended
            data = bytearray(base)
            for _ in range(int(r.integers(1, 6))):
                data[int(r.integers(0, len(data)))] = int(r.integers(0, 256))
            if r.random() < 0.3:
                data = data[:int(r.integers(0, len(data)))]
            if r.random() < 0.2:
                data += bytes(r.integers(0, 256, int(r.integers(1, 10)), dtype=np.uint8))
            return bytes(data)
        if kind == 7:
            return msgpack.packb(self.value())
        if kind == 8:
            return bytes(r.integers(0, 256, int(r.integers(0, 300)), dtype=np.uint8))
        return bytes(r.integers(0, 256, int(r.integers(1025, 4000)), dtype=np.uint8))  # over the 1 KiB cap


def check_message(msg) -> str | None:
    """Why an accepted message breaks the protocol's promises, or None."""
    arrays = ("q", "dq", "goal_pos", "goal_quat") if isinstance(msg, StateMsg) else ("ddq",)
    shapes = {"q": 7, "dq": 7, "goal_pos": 3, "goal_quat": 4, "ddq": 7}
    for name in arrays:
        a = getattr(msg, name)
        if a.dtype != np.float64 or a.shape != (shapes[name],) or not np.all(np.isfinite(a)) or a.flags.writeable:
            return f"{name} {a!r}"
    if isinstance(msg, StateMsg) and abs(np.linalg.norm(msg.goal_quat) - 1.0) > 1e-9:
        return "quaternion not unit"
    return None


def fuzz_decoder(kind: str, count: int, rng: np.random.Generator) -> dict:
    fz = Fuzzer(kind, rng)
    rejects = RejectCounter(f"fuzz-{kind}", log_first=0)
    accepted, broken = 0, []
    for _ in range(count):
        got = decode(fz.draw(), kind)
        if got.message is not None:
            accepted += 1
            why = check_message(got.message)
            if why:
                broken.append(why)
        else:
            rejects.add(got.reason, got.detail)
    ok = accepted + rejects.total == count and not broken
    return {"count": count, "accepted": accepted, "rejected": rejects.total,
            "by_reason": rejects.summary()["by_reason"], "broken_accepts": broken[:5], "ok": ok}


def fuzz_solver_socket(count: int, rng: np.random.Generator, batch: int = 200) -> dict:
    import zmq

    from shared.config import load_config
    from shared.arms.fr3 import FR3
    from solver_side.planner import Planner
    from solver_side.server import SolverServer

    ctx = zmq.Context()
    # every message decoded: the per-client share (server.client_decodes) would drop most of a burst unread
    cfg = load_config(overrides=['server.endpoint="tcp://127.0.0.1:*"', 'server.auth="none"', "server.read_budget=256",
                                 "server.client_decodes=256"])
    server = SolverServer(cfg, Planner(cfg, FR3().kinematic_chain(), "cpu"), context=ctx)
    stop = threading.Event()
    crash: list[BaseException] = []

    def serve() -> None:
        try:
            while not stop.is_set():
                server.serve_once(20)
        except BaseException as exc:  # reported, and the run fails
            crash.append(exc)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.setsockopt(zmq.SNDHWM, 0)
    dealer.connect(server.endpoint)
    fz = Fuzzer("state", rng)

    def handled() -> int:
        return (server.rejects.total + server.solves + server.stale_dropped + server.old_run_dropped
                + server.duplicate_dropped + server.out_of_order_dropped + server.flood_dropped)

    sent = 0
    t0 = time.monotonic()
    while sent < count and not crash:
        n = min(batch, count - sent)
        for _ in range(n):
            if rng.random() < 0.02:
                dealer.send_multipart([fz.draw() for _ in range(int(rng.integers(2, 4)))])
            else:
                dealer.send(fz.draw())
        sent += n
        end = time.monotonic() + 30.0
        while handled() < sent and time.monotonic() < end and not crash:
            time.sleep(0.002)
    while dealer.poll(50):  # replies to the valid states that were solved
        dealer.recv()
    stop.set()
    thread.join(5)
    out = {"sent": sent, "rejected": server.rejects.total, "by_reason": server.rejects.summary()["by_reason"],
           "solved": server.solves, "stale_dropped": server.stale_dropped, "old_run_dropped": server.old_run_dropped,
           "duplicate_dropped": server.duplicate_dropped, "out_of_order_dropped": server.out_of_order_dropped,
           "flood_dropped": server.flood_dropped, "wall_s": round(time.monotonic() - t0, 1),
           "crash": repr(crash[0]) if crash else None}
    out["ok"] = not crash and handled() == sent
    dealer.close()
    server.close()
    ctx.term()
    return out


def fuzz_robot_socket(count: int, rng: np.random.Generator, batch: int = 200) -> dict:
    import zmq

    from robot_side.link import SolverLink

    ctx = zmq.Context()
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    router.setsockopt(zmq.SNDHWM, 0)
    router.bind("tcp://127.0.0.1:*")
    link = SolverLink(router.getsockopt_string(zmq.LAST_ENDPOINT), context=ctx)
    link.socket.setsockopt(zmq.RCVHWM, 0)
    while not link.send(StateMsg(seq=0, t_send_ns=0, q=np.zeros(7), dq=np.zeros(7), goal_pos=np.zeros(3),
                                 goal_quat=[1.0, 0.0, 0.0, 0.0], goal_id=0)):
        time.sleep(0.01)
    identity, _ = router.recv_multipart()
    fz = Fuzzer("command", rng)
    seen = [0]

    def on_receive(cmd, t_recv_ns) -> bool:
        seen[0] += 1
        return False

    sent, crash = 0, None
    t0 = time.monotonic()
    try:
        while sent < count:
            n = min(batch, count - sent)
            for _ in range(n):
                if rng.random() < 0.02:
                    router.send_multipart([identity] + [fz.draw() for _ in range(int(rng.integers(2, 4)))])
                else:
                    router.send_multipart([identity, fz.draw()])
            sent += n
            end = time.monotonic() + 30.0
            while link.received + link.rejects.total < sent and time.monotonic() < end:
                link.collect(2**62, time.monotonic_ns() + 5_000_000, on_receive)
    except BaseException as exc:  # reported, and the run fails
        crash = repr(exc)
    out = {"sent": sent, "received": link.received, "rejected": link.rejects.total,
           "by_reason": link.rejects.summary()["by_reason"], "wall_s": round(time.monotonic() - t0, 1),
           "crash": crash}
    out["ok"] = crash is None and link.received + link.rejects.total == sent and seen[0] == link.received
    link.close()
    router.close()
    ctx.term()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--count", type=int, default=100_000, help="messages per target (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    p.add_argument("--no-sockets", action="store_true", help="fuzz the decoders only")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    a = p.parse_args(argv)
    if a.count < 1:
        print("error: invalid --count = %r: expected an integer >= 1" % a.count, file=sys.stderr)
        return 2
    import logging

    logging.basicConfig(level=logging.ERROR)  # the rejects are counted; their log lines would flood
    rng = np.random.default_rng(a.seed)
    results = {"count": a.count, "seed": a.seed,
               "decode_state": fuzz_decoder("state", a.count, rng),
               "decode_command": fuzz_decoder("command", a.count, rng)}
    if not a.no_sockets:
        results["solver_socket"] = fuzz_solver_socket(a.count, rng)
        results["robot_socket"] = fuzz_robot_socket(a.count, rng)
    for name, r in results.items():
        if isinstance(r, dict):
            print(f"{name:<15} ok={r['ok']} " + ", ".join(f"{k}={v}" for k, v in r.items() if k != "ok"), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2) + "\n")
    ok = all(r["ok"] for r in results.values() if isinstance(r, dict))
    print(f"fuzz_protocol: {'PASS' if ok else 'FAIL'}: {a.count} messages per target, seed {a.seed}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""What recording every tick (--record) costs the 1 kHz loop.

1. The loop's own share, per set of sinks of the tick's record (none, --trace, --record, both), timed over --ticks
   calls each, p50/p99/max/mean: ``RobotLoop._record_tick`` (the row written once from robot_side.tick_record's
   table, then handed to each sink: the trace block, the recording's shared-memory ring) and ``RobotLoop._track``
   (all of the tick's bookkeeping after the torque is out: pose, errors, manipulability, contacts, the record).
   Also the writer process's cost per row: the /simppi/tick message (TickLayout.encoder) and its json.dumps, best
   mean of 7 repeats of 5000 rows (random values; the writer runs at nice 19, off the loop's path).
2. With --loopback SECONDS: the realtime loopback run twice, without and with --record, side by side (deadline
   misses, tick overruns, start jitter, round trip), on --device.

    python scripts/bench_recording.py                                  # 1 only
    python scripts/bench_recording.py --loopback 60 --device cuda      # both, on a GPU host
    python scripts/bench_recording.py --loopback 20 --device cpu --set mppi.samples=16 --set mppi.steps=8 \
        --set mppi.coarse_steps=2                                      # a CPU solver small enough for the tick
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from robot_side.link import SolverLink
from robot_side.loop import RobotLoop
from harness.loopback import LoopbackOptions, run_loopback
from robot_side.plants.mujoco_plant import MujocoPlant
from robot_side.recording import Recorder
from robot_side.tick_record import TickLayout
from shared.config import load_config
from shared.goals import Goal, GoalSchedule
from shared.arms.fr3 import READY_Q, FR3
from shared.stats import LatencyStats


SINKS = {"none": (False, False), "trace": (True, False), "record": (False, True), "trace+record": (True, True)}


def loop_share(ticks: int, sinks: str) -> dict:
    """Time RobotLoop._record_tick and RobotLoop._track with the sinks ``sinks`` (a key of SINKS). With a recorder,
    each block of 1000 calls takes at least 1 s (the rate of the 1 kHz loop), so that the writer keeps up: a dropped
    row skips the copy and would make a push look cheaper."""
    trace, record = SINKS[sinks]
    cfg = load_config()
    model = FR3()
    plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s)
    link = SolverLink("tcp://127.0.0.1:9", cfg.server.max_message_bytes)  # never used
    schedule = GoalSchedule([Goal(0.0, (0.65, 0.1, 0.65), (0.0, 1.0, 0.0, 0.0))])
    out = {"ticks": ticks}
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "bench.mcap", arm="fr3") if record else None  # with /tf, /joint_states
        loop = RobotLoop(cfg, model, plant, link, schedule, trace=trace, recorder=rec)
        loop._allocate_trace(2 * ticks)
        q, dq, tau = np.asarray(READY_Q), np.zeros(7), np.zeros(7)
        rot, pos, mani = loop.kin.pose_and_manipulability(q)
        calls = {"record_tick": lambda k: loop._record_tick(k, k * 1e-3, q, dq, tau, 0, True, pos, rot, 0.1, 0.2,
                                                            mani, 0, 0),
                 "track": lambda k: loop._track(k, k * 1e-3, q, dq, tau, 0, True)}
        for i, (name, call) in enumerate(calls.items()):
            stats = LatencyStats()
            block = time.monotonic()
            for k in range(i * ticks, (i + 1) * ticks):
                t0 = time.perf_counter_ns()
                call(k)
                stats.record_us((time.perf_counter_ns() - t0) / 1e3)
                if k % 1000 == 999:  # the writer gets the time it has at 1 kHz: 1000 rows a second at most
                    time.sleep(max(0.0, block + 1.0 - time.monotonic()) if record else 0.05)
                    block = time.monotonic()
            out[name] = stats.summary_us()
        out["dropped"] = rec.close({}).dropped if rec is not None else 0
    link.close()
    return out


def writer_encode(rows: int = 5000) -> dict:
    """The writer's encoding of one row (message dict and json.dumps), best mean of 7 repeats of ``rows`` rows; and
    of the arm's messages for Foxglove's 3D panel (robot_side.arm_scene: /tf's foxglove.FrameTransforms and
    /joint_states' foxglove.JointStates, written every pose_every = 10 rows), per message pair."""
    import timeit

    from robot_side.arm_scene import ArmScene

    layout = TickLayout(7)
    encode = layout.encoder()
    row = np.random.default_rng(0).normal(size=layout.width)
    best = min(timeit.repeat(lambda: json.dumps(encode(row)).encode(), number=rows, repeat=7)) / rows
    scene, q = ArmScene("fr3"), row[layout.slices["q"]]
    pairs = rows // 10
    arm = min(timeit.repeat(lambda: (scene.frame_transforms(0, q), scene.joint_states(0, q, q, q)), number=pairs,
                            repeat=7)) / pairs
    return {"width": layout.width, "us_per_row": best * 1e6, "bytes": len(json.dumps(encode(row)).encode()),
            "arm_us_per_pair": arm * 1e6, "arm_bytes": len(scene.frame_transforms(0, q)) +
            len(scene.joint_states(0, q, q, q))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", type=int, default=20000, help="calls for the loop's share, per sink set and per "
                   "timed call (default 20000: with a recorder 20 s each at 1 kHz)")
    p.add_argument("--loopback", type=float, metavar="SECONDS", help="also run the realtime loopback twice")
    p.add_argument("--device", default="auto", help="solver device for --loopback (default auto)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides of the loopback (e.g. a small N for a CPU solver)")
    p.add_argument("--json", metavar="PATH")
    a = p.parse_args(argv)
    out = {"loop_share": {}}
    for sinks in SINKS:
        r = out["loop_share"][sinks] = loop_share(a.ticks, sinks)
        rt, tr = r["record_tick"], r["track"]
        print(f"sinks {sinks:<12} RobotLoop._record_tick p50 {rt['p50_us']:.1f} us, p99 {rt['p99_us']:.1f} us, max "
              f"{rt['max_us']:.1f} us; _track p50 {tr['p50_us']:.1f} us, p99 {tr['p99_us']:.1f} us, max "
              f"{tr['max_us']:.1f} us; over {r['ticks']} ticks each ({r['dropped']} rows dropped)", flush=True)
    w = out["writer_encode"] = writer_encode()
    print(f"writer: one row of {w['width']} float64 as a /simppi/tick message: {w['us_per_row']:.2f} us ({w['bytes']} "
          "bytes of JSON, before compression)", flush=True)
    print(f"writer: the arm's /tf and /joint_states (every 10th row): {w['arm_us_per_pair']:.1f} us a pair "
          f"({w['arm_bytes']} bytes of protobuf), {w['arm_us_per_pair'] / 10:.1f} us per row", flush=True)
    if a.loopback:
        with tempfile.TemporaryDirectory() as tmp:
            for label, record in (("without --record", None), ("with --record", str(Path(tmp) / "run.mcap"))):
                s = run_loopback(LoopbackOptions(mode="realtime", duration_s=a.loopback, device=a.device,
                                                 record=record, overrides=a.overrides))
                rb = s["robot"]
                out[label] = s
                print(f"{label:<17} misses {rb['deadline_misses']} of {rb['ticks']}, overruns {rb['tick_overruns']}, "
                      f"jitter p99 {rb['jitter_us']['p99']:.0f} us max {rb['jitter_us']['max']:.0f} us, rtt p50 "
                      f"{rb['rtt_us']['p50']:.0f} p99 {rb['rtt_us']['p99']:.0f} max {rb['rtt_us']['max']:.0f} us")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

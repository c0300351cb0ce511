#!/usr/bin/env python3
"""What recording every tick (--record) costs the 1 kHz loop.

1. The loop's own share: RobotLoop._record (fill one row, one ring push) timed over --ticks calls, p50/p99/max.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot_side.link import SolverLink  # noqa: E402
from robot_side.loop import RobotLoop  # noqa: E402
from harness.loopback import LoopbackOptions, run_loopback  # noqa: E402
from robot_side.plants.mujoco_plant import MujocoPlant  # noqa: E402
from robot_side.recording import Recorder  # noqa: E402
from shared.config import load_config  # noqa: E402
from shared.goals import Goal, GoalSchedule  # noqa: E402
from shared.robot_model import READY_Q, RobotModel  # noqa: E402
from shared.stats import LatencyStats  # noqa: E402


def loop_share(ticks: int) -> dict:
    cfg = load_config()
    model = RobotModel()
    plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s)
    link = SolverLink("tcp://127.0.0.1:9", cfg.server.max_message_bytes)  # never used
    schedule = GoalSchedule([Goal(0.0, (0.65, 0.1, 0.65), (0.0, 1.0, 0.0, 0.0))])
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "bench.mcap")
        loop = RobotLoop(cfg, model, plant, link, schedule, recorder=rec)
        q, dq = np.asarray(READY_Q), np.zeros(7)
        rot, pos, mani = loop.kin.pose_and_manipulability(q)
        stats = LatencyStats()
        for k in range(ticks):
            t0 = time.perf_counter_ns()
            loop._record(k * 1e-3, q, dq, np.zeros(7), 0, rot, pos, 0.1, 0.2, mani, 0, True)
            stats.record_us((time.perf_counter_ns() - t0) / 1e3)
            if k % 1000 == 999:
                time.sleep(0.05)  # let the writer keep up, as it does at 1 kHz
        rec_stats = rec.close({})
    link.close()
    s = stats.summary()
    return {"ticks": ticks, "p50_us": s["p50"], "p99_us": s["p99"], "max_us": s["max"], "mean_us": s["mean"],
            "dropped": rec_stats.dropped}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", type=int, default=20000, help="calls for the loop's share (default 20000)")
    p.add_argument("--loopback", type=float, metavar="SECONDS", help="also run the realtime loopback twice")
    p.add_argument("--device", default="auto", help="solver device for --loopback (default auto)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides of the loopback (e.g. a small N for a CPU solver)")
    p.add_argument("--json", metavar="PATH")
    a = p.parse_args(argv)
    out = {"loop_share": loop_share(a.ticks)}
    r = out["loop_share"]
    print(f"RobotLoop._record per tick: p50 {r['p50_us']:.1f} us, p99 {r['p99_us']:.1f} us, max {r['max_us']:.1f} "
          f"us over {r['ticks']} ticks ({r['dropped']} rows dropped)")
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

#!/usr/bin/env python3
"""What the world costs (issue 15): the state message's size and its encode/decode times with 0, 16 and 64
obstacles, the robot's per-tick world work, the solver's set_world, and the MuJoCo plant's obstacle slots.

    python scripts/bench_world.py [--json world.json] [--repeat 2000]

Each time is the median over ``--repeat`` calls, best of 5 rounds (microseconds, on this machine, one process).
The world travels whole with every state (shared.protocol); the alternative, a revision number and the world only
when it changed, would cost the 0-obstacle size on a tick without a change, but a moving obstacle changes the world
every tick, so it saves nothing then and needs a resend rule when a state is lost: the table prints both sizes.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from shared.protocol import StateMsg, decode, encode_state
from shared.arms.fr3 import READY_Q
from shared.world import KINDS, W_MAX, World, obstacle


def moving_world(n: int, seed: int = 0) -> World:
    rng = np.random.default_rng(seed)
    obs = []
    for i in range(n):
        kind = KINDS[i % 3]
        size = {"half_extents": [0.1, 0.05, 0.2]} if kind == "box" else {"radius": 0.05}
        if kind == "capsule":
            size["half_length"] = 0.1
        q = rng.normal(size=4)
        obs.append(obstacle({"id": i, "kind": kind, "position": rng.uniform(-1, 1, 3).tolist(),
                             "quaternion": (q / np.linalg.norm(q)).tolist(),
                             "velocity": rng.uniform(-0.2, 0.2, 3).tolist(), **size}))
    return World(obs)


def timed_us(fn, repeat: int) -> float:
    """Median per-call time [us] over ``repeat`` calls, best of 5 rounds."""
    best = []
    for _ in range(5):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter_ns()
            fn()
            times.append(time.perf_counter_ns() - t0)
        best.append(statistics.median(times) / 1e3)
    return min(best)


def state_of(world: World, seq: int = 1) -> StateMsg:
    return StateMsg(seq=seq, t_send_ns=time.monotonic_ns(), q=READY_Q, dq=np.zeros(7), goal_pos=[0.5, 0.0, 0.5],
                    goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0, run=7, world=world.wire_rows(), world_rev=world.rev)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", help="write the results as JSON")
    p.add_argument("--repeat", type=int, default=2000)
    a = p.parse_args()
    out: dict = {"repeat": a.repeat, "message": [], "robot": [], "solver": [], "plant": {}}

    print("obstacles | state bytes | encode us | decode us | StateMsg (copy) us | World.advance us (moving)")
    for n in (0, 16, W_MAX):
        world = moving_world(n)
        msg = state_of(world)
        data = encode_state(msg)
        assert decode(data, "state").message is not None
        row = {"obstacles": n, "bytes": len(data),
               "encode_us": timed_us(lambda m=msg: encode_state(m), a.repeat),
               "decode_us": timed_us(lambda d=data: decode(d, "state"), a.repeat),
               "state_msg_us": timed_us(lambda w=world: state_of(w), a.repeat),
               "advance_us": timed_us(lambda w=world: w.advance(0.5), a.repeat)}
        out["message"].append(row)
        print(f"{n:9d} | {row['bytes']:11d} | {row['encode_us']:9.1f} | {row['decode_us']:9.1f} | "
              f"{row['state_msg_us']:18.1f} | {row['advance_us']:.1f}")
    out["revision_scheme_unchanged_tick_bytes"] = out["message"][0]["bytes"]

    from shared.config import load_config
    from shared.arms.fr3 import FR3

    cfg = load_config()
    model = FR3()
    try:
        from solver_side.planner import Planner

        planner = Planner(cfg, model.kinematic_chain(), "cpu")
        print("obstacles | Planner.set_world us, rows changed (CPU) | rows unchanged")
        for n in (0, 16, W_MAX):
            rows = [moving_world(n, seed=s).wire_rows().copy() for s in (1, 2)]
            flip = [0]

            def changed(r=rows, f=flip):
                f[0] ^= 1
                planner.set_world(r[f[0]], 1)

            row = {"obstacles": n, "changed_us": timed_us(changed, a.repeat),
                   "unchanged_us": timed_us(lambda r=rows[0]: planner.set_world(r, 1), a.repeat)}
            out["solver"].append(row)
            print(f"{n:9d} | {row['changed_us']:38.1f} | {row['unchanged_us']:.1f}")
    except Exception as exc:  # the solver side needs warp; say so and go on
        print(f"solver part skipped: {exc}")

    import mujoco

    from robot_side.plants.mujoco_plant import MujocoPlant

    for slots in (0, W_MAX):
        plant = MujocoPlant(model, cfg.plant, 0.001, obstacle_slots=slots)
        plant.reset(np.array(READY_Q))
        out["plant"][f"mj_step_us_{slots}_slots"] = timed_us(lambda pl=plant: mujoco.mj_step(pl.model, pl.data),
                                                              a.repeat)
    plant = MujocoPlant(model, cfg.plant, 0.001, obstacle_slots=W_MAX)
    plant.reset(np.array(READY_Q))
    world = moving_world(W_MAX)
    plant.set_world(world)
    out["plant"]["set_world_us_moving_64"] = timed_us(lambda: plant.set_world(world), a.repeat)

    def reconfigure():
        world.rev += 1  # as an add/remove would: kinds, sizes and mj_setConst
        plant.set_world(world)

    out["plant"]["set_world_us_new_revision_64"] = timed_us(reconfigure, max(50, a.repeat // 20))
    print("plant: " + ", ".join(f"{k} {v:.1f}" for k, v in out["plant"].items()))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Search a start pose for an arm file: inside the limits with a margin, collision-free by exact distances, the
controlled frame clear of the base and the floor, and the best conditioned of the samples (the largest smallest
singular value of the frame's Jacobian): shared.arms.start_pose.search_start_pose. Prints the ``start_q = [...]`` line
to put in the file, and the pose's figures.

    python scripts/arm_start_pose.py docs/arm_files/z1.toml
    python scripts/arm_start_pose.py my_arm.toml --samples 5000 --seed 1

The file may leave start_q out (every other key is checked as usual).
"""

from __future__ import annotations

import argparse
import sys
import time

from shared.arms.arm_file import load_arm_file
from shared.arms.start_pose import search_start_pose
from shared.errors import SimppiError


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("arm", help="the arm file (TOML)")
    p.add_argument("--samples", type=int, default=2000, help="configurations drawn (default 2000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--margin", type=float, default=0.1, help="fraction of each joint's range kept clear at either "
                   "end (default 0.1)")
    p.add_argument("--clearance", type=float, default=0.01, help="exact self-distance at least this [m] (0.01)")
    a = p.parse_args(argv)
    t0 = time.monotonic()
    try:
        q, figures = search_start_pose(load_arm_file(a.arm, need_start=False), a.samples, a.seed, a.margin,
                                       a.clearance)
    except SimppiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"start_q = [{', '.join(repr(v) for v in q)}]")
    print(f"# smallest singular value of the Jacobian {figures['sigma_min']:.3f}, self-distance "
          f"{figures['clearance_m'] * 1e3:.1f} mm, frame at ({figures['x_m']:.3f}, {figures['y_m']:.3f}, "
          f"{figures['z_m']:.3f}) m; {figures['candidates']} of {figures['samples']} samples clear of the base and "
          f"the floor; {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""The pictures of README.md and docs/, regenerated from runs (none is hand-made).

Runs the loopback simulation twice in lockstep on --device (the paper's Fig. 11 target from the FR3 ready pose;
then the same with two obstacles near the path, a scene written here), each with --record, and writes to --out
(default docs/images/):

- ``arm_start_goal.png``: the arm at the first tick and at the last, side by side, the goal as a frame
  (robot_side.arm_render: MuJoCo's offscreen renderer, headless);
- ``arm_obstacles.png``: the obstacle run at its start and at its last tick;
- ``report_errors.png``: simppi-report's position and orientation errors of the first run.

    python scripts/make_pictures.py                      # about a minute or two on a 2-core CPU
    python scripts/make_pictures.py --duration 4 --device cuda
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SCENE = """\
[[obstacle]]
id = 1
kind = "sphere"
position = [0.55, -0.15, 0.45]
radius = 0.07

[[obstacle]]
id = 2
kind = "box"
position = [0.45, 0.35, 0.25]
half_extents = [0.08, 0.08, 0.08]
"""


def loopback(record: Path, duration_s: float, device: str, *extra: str) -> None:
    cmd = [sys.executable, str(ROOT / "scripts" / "loopback_sim.py"), "--mode", "lockstep", "--duration",
           str(duration_s), "--device", device, "--record", str(record), *extra]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def side_by_side(frames: list[np.ndarray], gap_px: int = 6) -> np.ndarray:
    h = frames[0].shape[0]
    gap = np.full((h, gap_px, 3), 255, dtype=np.uint8)
    parts = [frames[0]]
    for f in frames[1:]:
        parts += [gap, f]
    return np.concatenate(parts, axis=1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "docs" / "images"), help="folder (default docs/images)")
    p.add_argument("--duration", type=float, default=3.0, help="simulated seconds of each run (default 3)")
    p.add_argument("--device", default="cpu", help="solver device (default cpu)")
    p.add_argument("--no-obstacles", action="store_true", help="skip the obstacle run")
    a = p.parse_args(argv)
    from robot_side.arm_render import use_offscreen_backend

    why = use_offscreen_backend()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    import matplotlib.image

    from robot_side.arm_render import ArmPicture, recorded_frames
    from robot_side.recording import read_recording
    from robot_side.report import main as report_main

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory(prefix="simppi-pictures-") as tmp:
        tmp = Path(tmp)
        runs = [("arm_start_goal.png", tmp / "fig11.mcap", ())]
        if not a.no_obstacles:
            (tmp / "scene.toml").write_text(SCENE)
            runs.append(("arm_obstacles.png", tmp / "obstacles.mcap", ("--set", f'robot.scene="{tmp}/scene.toml"')))
        picture = ArmPicture("fr3", width=400, height=300)
        for name, record, extra in runs:
            loopback(record, a.duration, a.device, *extra)
            frames = recorded_frames(read_recording(record), [0, -1], picture)
            matplotlib.image.imsave(out / name, side_by_side(frames))
            written.append(out / name)
        picture.close()
        report_main([str(runs[0][1]), "--out", str(tmp / "report")])
        shutil.copyfile(tmp / "report" / "errors.png", out / "report_errors.png")
        written.append(out / "report_errors.png")
    for path in written:
        print(f"wrote {path} ({path.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

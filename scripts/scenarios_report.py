#!/usr/bin/env python3
"""Run the four constraint scenarios (simppi-scenario) and write docs/scenarios.md with their results and plots.

    python scripts/scenarios_report.py                    # runs all four in lockstep on the CPU (~15 min here),
                                                          # and the three constraint ones with their term off
    python scripts/scenarios_report.py --from /tmp/sc     # reuse NAME.json and NAME.png already in a folder
    python scripts/scenarios_report.py --from /tmp/sc --variant /tmp/sc1 "cost.fine_stride = 1"
                                                          # plus a section on the same four run with a change
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import shutil
import sys
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from harness.scenarios import SCENARIOS, own_term_off, run_scenario  # noqa: E402
from robot_side.tracking import DWELL_S  # noqa: E402

NAMES = ["joint_limit_yaw", "workspace_boundary", "self_collision", "local_minimum"]


def section(name: str, result: dict, image: str) -> str:
    sc, s = SCENARIOS[name], result["summary"]
    lines = [f"## `{name}` ({sc.figure})", "", f"Pass criteria: {sc.criteria}.", "",
             f"Result: **{'PASS' if result['passed'] else 'FAIL'}** ({result['mode']}, {s['duration_s']:.0f} s "
             f"simulated, solver on {s['solver']['device']}).", "", "| check | result | detail |", "|---|---|---|"]
    for c in result["checks"]:
        mark = "reported" if c["passed"] is None else ("pass" if c["passed"] else "FAIL")
        lines.append(f"| {c['name']} | {mark} | {c['detail']} |")
    lines += ["", f"Goals, reported (a pass line only where the criteria above say so: not every scenario's goal is "
              f"meant to be reached). Reached: inside the 1 mm / 0.01 rad band without a break for at least "
              f"{DWELL_S:g} s up to the goal's end; time: the start of that stay; 'in band': in it at the end, for "
              f"less.", "", "| goal | position [m] | reached | time [s] | final position error [mm] | final "
              "orientation error [rad] |", "|---|---|---|---|---|---|"]
    for i, g in enumerate(s["goals"]):
        t = "%.3f" % g["convergence_time_s"] if g["converged"] else "-"
        word = ("yes" if g["converged"] else f"in band ({g['settled_for_s']:.3f} s)"
                if g.get("settled_for_s") is not None else "no")
        lines.append(f"| {i} | {', '.join('%.3f' % v for v in g['position'])} | {word} | {t} | "
                     f"{g['final_pos_err_m'] * 1e3:.3f} | {g['final_ori_err_rad']:.4f} |")
    sf = s["robot"]["safety"]
    lines += ["", f"Joint-limit violations (ticks): {s['joint_limit_violations']}; minimum manipulability "
              f"{s['min_manipulability']:.4f}; ticks with self-contact: {s['contact_ticks']}. The robot's envelope "
              f"acted on: joint guard {sf['guard_ticks']} ticks, torque-rate limit {sf['rate_limited']}, torque "
              f"clamp {sf['torque_clamps']}, acceleration clamp {sf['accel_clamps']}; brakes "
              f"{s['robot']['brake_events']}.", ""]
    if "comparison" in result:
        comp = result["comparison"]
        lines += [f"Also run with {comp['label']} (`{' '.join(comp['overrides'])}`), reported:", "",
                  "| check | met | detail |", "|---|---|---|"]
        for c in comp["checks"]:
            mark = "reported" if c["passed"] is None else c["passed"]
            lines.append(f"| {c['name']} | {mark} | {c['detail']} |")
        cs = comp["summary"]
        lines += ["", f"Joint-limit violations (ticks) in that run: {cs['joint_limit_violations']}.", ""]
    lines += [f"![{name}]({image})", ""]
    return "\n".join(lines)


def variant_section(source: Path, label: str) -> str:
    """A compact account of the four scenarios run with a configuration change (their JSON in ``source``)."""
    lines = [f"## The same four with {label}", "",
             f"Run with `simppi-scenario NAME` under {label} (same machine, lockstep); each check as printed:", "",
             "| scenario | result | check | detail |", "|---|---|---|---|"]
    for name in NAMES:
        result = json.loads((source / f"{name}.json").read_text())
        for i, c in enumerate(result["checks"]):
            mark = "reported" if c["passed"] is None else ("pass" if c["passed"] else "FAIL")
            head = f"`{name}` | **{'PASS' if result['passed'] else 'FAIL'}**" if i == 0 else " | "
            lines.append(f"| {head} | {c['name']}: {mark} | {c['detail']} |")
    return "\n".join(lines + [""])


def term_off_section(results: dict[str, dict]) -> str:
    """The constraint scenarios run with their own cost term off: each should FAIL."""
    lines = ["## Each constraint scenario with its own cost term off", "",
             "The same run with the scenario's own cost term switched off (`simppi-scenario NAME --set OVERRIDE`); "
             "each must fail, or the scenario would not test that term (tests/test_scenarios.py checks it).", "",
             "| scenario | override | result | check | detail |", "|---|---|---|---|---|"]
    for name, result in results.items():
        for i, c in enumerate(result["checks"]):
            mark = "reported" if c["passed"] is None else ("pass" if c["passed"] else "FAIL")
            overrides = "`, `".join(own_term_off(name))
            head = (f"`{name}` | `{overrides}` | **{'PASS' if result['passed'] else 'FAIL'}**" if i == 0
                    else " | | ")
            lines.append(f"| {head} | {c['name']}: {mark} | {c['detail']} |")
        sf = result["summary"]["robot"]["safety"]
        lines.append(f"| | | | envelope | joint guard {sf['guard_ticks']} ticks, torque-rate limit "
                     f"{sf['rate_limited']}, contact ticks {result['summary']['contact_ticks']}, min manipulability "
                     f"{result['summary']['min_manipulability']:.4f} |")
    return "\n".join(lines + [""])


KEPT = re.compile(r"<!-- kept -->.*?<!-- /kept -->\n?", re.S)


def kept_sections(path: Path) -> list[str]:
    """Sections of the existing file between <!-- kept --> and <!-- /kept --> (written by hand, e.g. the obstacle
    runs of docs/collision.md), carried into the regenerated file unchanged."""
    return [m.group(0).rstrip("\n") + "\n" for m in KEPT.finditer(path.read_text())] if path.exists() else []


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="source", metavar="DIR", help="reuse NAME.json / NAME.png from DIR")
    p.add_argument("--device", default="cpu", help="solver device when running (default cpu)")
    p.add_argument("--out", default=str(ROOT / "docs"), help="docs folder (default docs/)")
    p.add_argument("--variant", nargs=2, metavar=("DIR", "LABEL"),
                   help="append the results in DIR of the four run with a configuration change LABEL")
    args = p.parse_args(argv)
    out = Path(args.out)
    (out / "img").mkdir(parents=True, exist_ok=True)
    parts = ["# Constraint scenarios", "",
             "The paper's constraint experiments (section IV-B.2, Fig. 6-8) and its local-minimum study (Fig. 12), "
             "run by `simppi-scenario NAME` through the robot loop's own tick (`RobotLoop`: control law eq. 39-40, "
             "safety envelope, joint guard, torque-rate limit, watchdog) in lockstep, the planner in the same "
             "process behind an in-process link (harness/closed_loop.py; no sockets), MuJoCo FR3 plant, default "
             "configuration. CI runs the same four (`tests/test_scenarios.py`).", "",
             f"Generated by `python scripts/scenarios_report.py{' --from DIR' if args.source else ''}` on "
             f"{date.today().isoformat()}, {platform.node()} ({platform.processor() or platform.machine()}), "
             f"Python {platform.python_version()}.", ""]
    for name in NAMES:
        image = out / "img" / f"{name}.png"
        if args.source:
            result = json.loads((Path(args.source) / f"{name}.json").read_text())
            shutil.copy(Path(args.source) / f"{name}.png", image)
        else:
            result = run_scenario(name, "lockstep", args.device, plot=str(image))
        parts.append(section(name, result, f"img/{name}.png"))
    off = {}
    for name in (n for n in NAMES if own_term_off(n)):
        path = Path(args.source) / f"{name}_term_off.json" if args.source else None
        if path is not None and path.exists():
            off[name] = json.loads(path.read_text())
        elif not args.source:
            off[name] = run_scenario(name, "lockstep", args.device, own_term_off(name))
    if off:
        parts.append(term_off_section(off))
    if args.variant:
        parts.append(variant_section(Path(args.variant[0]), args.variant[1]))
    parts += kept_sections(out / "scenarios.md")
    (out / "scenarios.md").write_text("\n".join(parts))
    print(f"wrote {out / 'scenarios.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""docs/scenarios.md as pages of blocks: the generated sections (``constraints``: the four constraint scenarios and
their term-off table; ``obstacles`` and ``ur5``: harness.scenarios.report) between ``<!-- generated: PART -->``
markers, and the sections written by hand between ``<!-- kept -->`` markers, carried over unchanged. Regenerating
some parts keeps the others' blocks as they are in the file (:func:`assemble`)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from harness.scenarios import SCENARIOS, own_term_off
from robot_side.tracking import DWELL_S

NAMES = ["joint_limit_yaw", "workspace_boundary", "self_collision", "local_minimum"]
PARTS = ("constraints", "obstacles", "ur5")  # the generated parts, in page order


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
                     + ("- | - |" if g["final_pos_err_m"] is None else
                        f"{g['final_pos_err_m'] * 1e3:.3f} | {g['final_ori_err_rad']:.4f} |"))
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


def _heading(block: str) -> str | None:
    m = re.search(r"^## (.+)$", block, re.M)
    return m.group(1).strip() if m else None


BLOCK = re.compile(r"<!-- (?:generated: (\w+)|kept) -->\n(.*?)<!-- /(?:generated: \1|kept) -->\n?", re.S)


def _generated(part: str, body: str) -> str:
    return f"<!-- generated: {part} -->\n{body.rstrip()}\n<!-- /generated: {part} -->\n"


def assemble(old: str, new: dict[str, str]) -> str:
    """The page ``old`` with the generated parts in ``new`` written in: each in place of its own block, or of the
    kept (hand-written) block with its first ``##`` heading (the section the generator now writes), or, where the
    page has neither, after the generated parts before it in PARTS order. Other blocks stay as they are."""
    unknown = set(new) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown section {sorted(unknown)[0]!r}: expected one of {list(PARTS)}")
    by_heading = {_heading(body): part for part, body in new.items()}
    out: list[tuple[str | None, str]] = []  # (generated part or None, text)
    for m in BLOCK.finditer(old):
        part, body = m.group(1), m.group(2)
        if part is None and _heading(body) in by_heading:
            part = by_heading[_heading(body)]
        if part is None:
            out.append((None, f"<!-- kept -->\n{body.rstrip()}\n<!-- /kept -->\n"))
        elif all(p != part for p, _ in out):
            out.append((part, _generated(part, new.get(part, body))))
    for part in (p for p in PARTS if p in new and all(q != p for q, _ in out)):
        before = [i for i, (q, _) in enumerate(out) if q in PARTS[:PARTS.index(part)]]
        out.insert(before[-1] + 1 if before else 0, (part, _generated(part, new[part])))
    return "\n".join(text for _, text in out)


def constraints_part(source: Path | None, device: str, docs: Path, variant: tuple[str, str] | None,
                     generated_by: str) -> str:
    """The page's head and the four constraint scenarios (run, or read as NAME.json / NAME.png from ``source``),
    their term-off table, and with ``variant`` (DIR, LABEL) the four run with a configuration change."""
    import shutil

    from harness.scenarios.runner import run_scenario

    parts = ["# Constraint scenarios", "",
             "The paper's constraint experiments (section IV-B.2, Fig. 6-8) and its local-minimum study (Fig. 12), "
             "run by `simppi-scenario NAME` through the robot loop's own tick (`RobotLoop`: control law eq. 39-40, "
             "safety envelope, joint guard, torque-rate limit, watchdog) in lockstep, the planner in the same "
             "process behind an in-process link (harness/closed_loop.py; no sockets), MuJoCo FR3 plant, default "
             "configuration. CI runs the same four (`tests/test_scenarios.py`).", "", generated_by, ""]
    (docs / "img").mkdir(parents=True, exist_ok=True)
    for name in NAMES:
        image = docs / "img" / f"{name}.png"
        if source:
            result = json.loads((source / f"{name}.json").read_text())
            shutil.copy(source / f"{name}.png", image)
        else:
            result = run_scenario(name, "lockstep", device, plot=str(image))
        parts.append(section(name, result, f"img/{name}.png"))
    off = {}
    for name in (n for n in NAMES if own_term_off(n)):
        path = source / f"{name}_term_off.json" if source else None
        if path is not None and path.exists():
            off[name] = json.loads(path.read_text())
        elif not source:
            off[name] = run_scenario(name, "lockstep", device, own_term_off(name))
    if off:
        parts.append(term_off_section(off))
    if variant:
        parts.append(variant_section(Path(variant[0]), variant[1]))
    return "\n".join(parts)

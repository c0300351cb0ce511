"""Fig. 15: nine targets switched every 5 s, four of them out of reach.
"""

from __future__ import annotations

import numpy as np

from harness.closed_loop import Trace
from shared.goals import FIG11_POSITION
from shared.arms.fr3 import FR3
from .plots import plot_fig15
from .runner import Runner, band_time, fmt, fr3
from .sizes import DOWN_ROT, Sizes


def _fig15_targets() -> list[tuple[str, tuple[float, float, float], np.ndarray]]:
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # (kind, position, rotation); the infeasible ones are those of harness/scenes/fr3 (Fig. 7, Fig. 8), the
    # Fig. 8 pose turned 90 deg about the base z axis (joint 1 turns with it: self-colliding too), and a point
    # 0.2 m above the arm's reach (the flange can rise to about 1.2 m)
    return [("reachable", (0.5, 0.0, 0.5), DOWN_ROT), ("out of reach", (1.15, 0.0, 0.5), DOWN_ROT),
            ("reachable", (0.45, 0.3, 0.65), DOWN_ROT), ("self-colliding", (0.15, 0.0, 0.25), DOWN_ROT),
            ("reachable", (0.35, -0.3, 0.45), DOWN_ROT), ("out of reach", (0.0, 0.0, 1.45), DOWN_ROT),
            ("reachable", FIG11_POSITION, DOWN_ROT), ("self-colliding", (0.0, 0.15, 0.25), yaw90 @ DOWN_ROT),
            ("reachable", (0.5, 0.0, 0.5), DOWN_ROT)]


def _fig15_segment(tr: Trace, i: int, per: int, period_s: float) -> dict:
    """Target i's metrics: band time after its switch, errors at switch-out, response latency (5 mm closer)."""
    a, b = i * per, (i + 1) * per
    moved = np.nonzero(tr.pos_err[a:b] <= tr.pos_err[a] - 0.005)[0]
    return {"band": band_time(tr, a, b), "pos_mm": float(tr.pos_err[b - 1] * 1e3), "ori": float(tr.ori_err[b - 1]),
            "latency": float(moved[0] * period_s) if len(moved) else None,
            "mani": float(np.min(tr.manipulability[a:b])), "contacts": int(np.sum(tr.contacts[a:b] > 0))}


def fig15(r: Runner, sz: Sizes) -> dict:
    """Fig. 15: nine targets switched every 5 s, four unreachable or self-colliding; ours and STORM-like."""
    model = FR3()
    every = sz.extra["every_s"]
    targets = _fig15_targets()

    def goal_at(t: float):
        _, pos, rot = targets[min(len(targets) - 1, int(t // every))]
        return np.asarray(pos, dtype=np.float64), rot

    # each target is at rest until the switch (a jump, which central differences would stream as a velocity of
    # the jump over 0.2 ms for one tick: GoalSchedule.move refuses that)
    goal_at.velocity = lambda t: np.zeros(6)

    methods = [("ours", list(sz.overrides))] + ([("STORM-like", sz.extra["storm"])] if sz.extra.get("storm") else [])
    lim = model.limits
    segs, traces, checks = {}, {}, []
    for label, overrides in methods:
        cfg = fr3(*overrides)
        tr = r.run(label, cfg, model, goal_at, every * len(targets))
        per = int(round(every / cfg.robot.period_s))
        segs[label] = [_fig15_segment(tr, i, per, cfg.robot.period_s) for i in range(len(targets))]
        traces[label] = tr
        violations = int(np.sum(np.any((tr.q < lim.lower_rad) | (tr.q > lim.upper_rad), axis=1)))
        latencies = [s["latency"] for s in segs[label]]
        slowest = None if None in latencies else max(latencies)
        checks += [
            f"{label}: {'PASS' if tr.finite.all() else 'FAIL'} a command from a finite sample at every tick (no "
            f"stop): {int(np.sum(~tr.finite))} ticks without",
            f"{label}: {'PASS' if not np.any(tr.contacts) else 'FAIL'} no self-contact (MuJoCo) at any tick: "
            f"{int(np.sum(tr.contacts > 0))} ticks with; {violations} ticks outside a joint limit",
            f"{label}: {'PASS' if np.min(tr.manipulability) >= 0.02 else 'FAIL'} manipulability >= 0.02 "
            f"throughout (Fig. 7's criterion): minimum {float(np.min(tr.manipulability)):.4g}",
            f"{label}: {'PASS' if slowest is not None and slowest <= 0.5 else 'FAIL'} 5 mm closer to every new "
            f"target within 0.5 s of its switch (immediate adaptation): slowest {fmt(slowest)} s"]
    rows = []
    for i, (kind, pos, _) in enumerate(targets):
        row = [i + 1, kind, " ".join(f"{v:g}" for v in pos)]
        for label, _ in methods:
            g = segs[label][i]
            row += [fmt(g["band"]), fmt(g["pos_mm"]), fmt(g["ori"]), fmt(g["latency"]), fmt(g["mani"])]
        rows.append(row)
    columns = ["target", "kind", "position [m]"]
    for label, _ in methods:
        columns += [f"{label}: band at [s]", f"{label}: pos. error at switch-out [mm]", f"{label}: ori. error "
                    "[rad]", f"{label}: 5 mm closer after [s]", f"{label}: min manipulability"]
    return {
        "columns": columns, "rows": rows,
        "summary": "Checks: " + "; ".join(checks) + ". The paper shows this experiment as a plot (STORM, ours, "
                   "cuRobo): ours and STORM move to the nearest feasible pose and adapt at once to each switch; "
                   "cuRobo stops at the infeasible targets ('IK solve fail'). cuRobo is not run here.",
        "setup": [f"FR3 from the ready pose, defaults (N = 128, K = 64, dynamic horizon, full cost, the goal-time "
                  f"target with informed samples for ours); nine targets "
                  f"(flange pointing down) switched every {every:g} s whether reached or not; four are infeasible: "
                  "two beyond the workspace, two reachable only in self-collision (the paper does not list its "
                  "targets; these are ours). The infeasible ones are Fig. 7's (1.15, 0, 0.5) and Fig. 8's "
                  "(0.15, 0, 0.25) of simppi-scenario, that pose turned 90 deg about the base z axis, and a point "
                  "0.2 m above the flange's reach.",
                  "STORM-like: conventional MPPI, N = 500, K = 30, fixed dt = 0.02 s, the rest of our cost "
                  "(tracking eq. 28, as ours)." if len(methods) > 1 else "Only our method is run."],
        "plot": lambda f: plot_fig15(f, traces, targets, every),
    }

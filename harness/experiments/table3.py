"""Table III: STORM-like configurations (conventional MPPI, eq. 43) against ours.
"""

from __future__ import annotations

import numpy as np

from shared.arms.fr3 import FR3
from .plots import plot_pos_ori
from .runner import Runner, band_time, constant, downsample, fmt, fr3, solve_ms
from .sizes import DOWN_ROT, FIG11_GOAL, Sizes


def table3_summary(rows: list[list[str]]) -> str:
    """Issue 12's Table III target: ours (single-instance) below both STORM-like rows (L2 pose error)."""
    ours = float(next(r for r in rows if r[0].startswith("Proposed"))[3])
    storm = [float(r[3]) for r in rows if r[0].startswith("STORM")]
    verdict = "met" if all(ours < v for v in storm) else "missed"
    return (f"simppi's target (ours below both STORM-like rows): {verdict}; ours {ours:g} against "
            + ", ".join(f"{v:g}" for v in storm)
            + " (" + ", ".join(f"{v / ours:.3g} x ours" for v in storm) + ").")


def table3(r: Runner, sz: Sizes) -> dict:
    """Table III: STORM-like configurations against ours, all with STORM's cost eq. 43: L2 pose error at 10 s."""
    model = FR3()
    ours = ['cost.tracking.form="eq43"', *sz.extra.get("ours", [])]
    cases = (("STORM-like, default (N 500, K 30)", sz.extra["storm_default"], 105_000, 0.380, 4.62),
             ("STORM-like (N 128, K 64)", sz.extra["storm_ours"], 57_344, 0.744, 4.61),
             ("Proposed (single-instance)", ours, 896, 0.0309, 0.255))
    rows, traces = [], {}
    for label, overrides, paper_samples, paper_err, paper_ms in cases:
        cfg = fr3(*overrides)
        tr = r.run(label, cfg, model, constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
        window = tr.t_s >= tr.t_s[-1] - min(0.5, tr.t_s[-1] / 2)
        l2 = float(np.mean(np.hypot(tr.pos_err[window], tr.ori_err[window])))
        rows.append([label, cfg.mppi.samples * cfg.mppi.control_steps * 7, paper_samples, fmt(l2), fmt(paper_err),
                     fmt(tr.pos_err[-1]), fmt(tr.ori_err[-1]), fmt(band_time(tr)), fmt(solve_ms(tr)), fmt(paper_ms)])
        traces[label] = downsample(tr)
    return {
        "columns": ["method", "N x K x P (ours)", "paper", "L2 pose error (ours)", "paper", "final pos. error [m]",
                    "final ori. error [rad]", "band at [s]", "mean solve [ms] (ours, CPU)", "paper [ms] (GPU)"],
        "rows": rows, "traces": traces, "summary": table3_summary(rows),
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s; every run "
                  "with STORM's pose cost eq. 43 (cost.tracking.form = \"eq43\", w_pos = "
                  f"{fr3().cost.tracking.w_pos:g}, w_ori = {fr3().cost.tracking.w_ori:g}) and the rest of our cost "
                  "and defaults (ours: the goal-time target and informed samples, which apply to single-instance "
                  "sampling only).",
                  "STORM-like: conventional MPPI (Algorithm 1, mppi.method = \"conventional\"), fixed dt = 0.02 s "
                  "on every step (coarse_steps = K); default N = 500, K = 30, 'our parameters' N = 128, K = 64. "
                  "This is STORM's sampling and cost in our kernels, not STORM itself.",
                  "L2 pose error: mean of sqrt(|p - p_goal|^2 + angle(R_goal^T R)^2) over the last 0.5 s."],
        "plot": lambda f: plot_pos_ori(f, traces, "Table III / Fig. 14: STORM-like vs ours (eq. 43)"),
    }

"""Fig. 9: single-instance against spline sampling at a fixed horizon.
"""

from __future__ import annotations

from shared.config import PAPER_SETTINGS
from shared.arms.fr3 import FR3
from .plots import plot_errors
from .runner import Runner, band_time, constant, downsample, e_cur_time, fmt, fr3, solve_ms
from .sizes import DOWN_ROT, FIG11_GOAL, Sizes


def fig9(r: Runner, sz: Sizes) -> dict:
    """Fig. 9: single-instance vs spline sampling with the same fixed horizon (dt2 = dt1 = 1 ms)."""
    model = FR3()
    rows, traces, times = [], {}, {}
    paper = {"single_instance": ("1.63", "0.255"), "spline": ("(plot only)", "0.372")}
    for method, label in (("single_instance", "Proposed (single-instance)"), ("spline", "Spline (2 knots)")):
        cfg = fr3(*PAPER_SETTINGS, f'mppi.method="{method}"', 'horizon.mode="fixed"', "horizon.fixed_dt2_s=0.001",
                  *sz.overrides)
        tr = r.run(label, cfg, model, constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
        times[method] = solve_ms(tr)
        rows.append([label, fmt(e_cur_time(tr, 1e-4)), fmt(e_cur_time(tr, 1e-3)), fmt(band_time(tr)),
                     paper[method][0], fmt(tr.pos_err[-1] * 1e3), fmt(tr.ori_err[-1]), fmt(times[method]),
                     paper[method][1]])
        traces[label] = downsample(tr)
    ratio = times["spline"] / times["single_instance"]
    return {
        "columns": ["method", "e_cur < 1e-4 at [s]", "e_cur < 1e-3 at [s]", "1 mm / 0.01 rad band at [s]",
                    "paper: e_cur < 1e-4 at [s]", "final pos. error [mm]", "final ori. error [rad]",
                    "mean solve [ms] (ours, CPU)", "paper solve [ms] (GPU)"],
        "rows": rows, "traces": traces,
        "summary": f"Spline / single-instance solve time: {ratio:.3g} here (paper: 1.46).",
        "setup": ["FR3 from the ready pose to the Fig. 11 target [0.65, 0.1, 0.65], quaternion (0, 1, 0, 0); the "
                  "paper's N = 128, K = 64 and full cost; both methods at the same fixed horizon dt2 = dt1 = 1 ms "
                  "(horizon.mode = \"fixed\", fixed_dt2_s = 0.001: 64 ms), as the paper compares them.",
                  "Both with the paper's own settings (shared.config.PAPER_SETTINGS: lambda = 1, purely random "
                  "samples, w_ori = 10), so that only the sampling differs: simppi's goal-time target and informed "
                  "samples apply to single-instance sampling only.",
                  "Spline: mppi.method = \"spline\" (cubic through two knots per rollout)."],
        "plot": lambda f: plot_errors(f, traces, "e_cur (eq. 26)", "e_cur", "Fig. 9: single-instance vs spline",
                                       hline=1e-4),
    }

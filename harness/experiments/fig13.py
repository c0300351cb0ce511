"""Fig. 13: the dynamic horizon's eB1 x eB2.
"""

from __future__ import annotations

import numpy as np

from shared.robot_model import RobotModel
from .plots import plot_grid
from .runner import Runner, band_time, constant, downsample, e_cur_time, fmt, fr3
from .sizes import DOWN_ROT, FIG11_GOAL, Sizes


def fig13(r: Runner, sz: Sizes) -> dict:
    """Fig. 13: eB1 in {0.6, 0.8, 1.0} x eB2 in {0.0125, 0.1, 0.4}: convergence (e_cur < 0.001)."""
    model = RobotModel()
    rows, traces = [], {}
    for eb1 in (0.6, 0.8, 1.0):
        for eb2 in (0.0125, 0.1, 0.4):
            label = f"eB1 = {eb1:g}, eB2 = {eb2:g}"
            tr = r.run(label, fr3(f"horizon.e_b1={eb1!r}", f"horizon.e_b2={eb2!r}", *sz.overrides), model,
                       constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
            rows.append([fmt(eb1), fmt(eb2), fmt(e_cur_time(tr, 1e-3)), fmt(band_time(tr)),
                         fmt(tr.pos_err[-1] * 1e3), fmt(tr.ori_err[-1]), fmt(float(np.mean(tr.dt2_s)))])
            traces[label] = downsample(tr)
    return {
        "columns": ["eB1", "eB2", "e_cur < 1e-3 at [s]", "1 mm / 0.01 rad band at [s]", "final pos. error [mm]",
                    "final ori. error [rad]", "mean dt2 [s]"],
        "rows": rows, "traces": traces,
        "summary": "The paper gives this study as plots only (no numbers): convergence is faster as eB1 and eB2 "
                   "grow (the horizon shortens sooner).",
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s each; defaults "
                  "except eB1 and eB2; convergence as in the paper: e_cur (eq. 26) < 0.001 from then on."],
        "plot": lambda f: plot_grid(f, traces, "Fig. 13: eB1 x eB2 (e_cur)"),
    }

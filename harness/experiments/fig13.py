"""Fig. 13: the dynamic horizon's eB1 x eB2.
"""

from __future__ import annotations

import numpy as np

from shared.arms.fr3 import FR3
from .plots import plot_grid
from .runner import Runner, band_time, constant, downsample, e_cur_time, fmt, fr3
from .sizes import DOWN_ROT, FIG11_GOAL, Sizes


def fig13(r: Runner, sz: Sizes) -> dict:
    """Fig. 13: eB1 in {0.6, 0.8, 1.0} x eB2 in {0.0125, 0.1, 0.4}: convergence (e_cur < 0.001)."""
    model = FR3()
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
        "summary": fig13_summary(rows),
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s each; defaults "
                  "except eB1 and eB2; convergence as in the paper: e_cur (eq. 26) < 0.001 from then on."],
        "plot": lambda f: plot_grid(f, traces, "Fig. 13: eB1 x eB2 (e_cur)"),
    }


def fig13_summary(rows: list[list[str]]) -> str:
    """The paper's reading of Fig. 13 (plots only: convergence faster as eB1 and eB2 grow) against ours: the fastest
    and slowest runs to e_cur < 1e-3, and in how many of the grid's lines the time falls as eB1 (eB2) grows."""
    t = {(float(row[0]), float(row[1])): (float(row[2]) if row[2] != "-" else float("inf")) for row in rows}
    eb1s, eb2s = sorted({a for a, _ in t}), sorted({b for _, b in t})

    def falls(values: list[float]) -> bool:
        return all(b < a for a, b in zip(values[:-1], values[1:], strict=True))

    by_eb1 = sum(falls([t[(a, b)] for a in eb1s]) for b in eb2s)
    by_eb2 = sum(falls([t[(a, b)] for b in eb2s]) for a in eb1s)
    fast, slow = min(t, key=t.get), max(t, key=t.get)

    def name(key: tuple[float, float]) -> str:
        return f"eB1 = {key[0]:g}, eB2 = {key[1]:g} ({'never' if t[key] == float('inf') else f'{t[key]:g} s'})"

    paper = ("The paper gives this study as plots only (no numbers), read there as convergence faster as eB1 and "
             "eB2 grow (the horizon shortens sooner).")
    if all(v == float("inf") for v in t.values()):
        return paper + " Here e_cur did not fall below 1e-3 in any run."
    return (paper + f" Here e_cur < 1e-3 came soonest at {name(fast)} and latest at "
            f"{name(slow)}; the time falls with every step up in eB1 in {by_eb1} of the {len(eb2s)} columns of eB2, "
            f"and with every step up in eB2 in {by_eb2} of the {len(eb1s)} rows of eB1.")

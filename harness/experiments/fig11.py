"""Fig. 11: a fixed against the dynamic dt2 (eq. 26-27) to the paper's goal.
"""

from __future__ import annotations

import numpy as np

from robot_side.tracking import FrameKinematics
from shared.config import PAPER_SETTINGS
from shared.arms.fr3 import FR3
from .plots import plot_errors
from .runner import Runner, band_time, constant, downsample, e_cur_time, fmt, fr3
from .sizes import DOWN_ROT, FIG11_DEADLINE_S, FIG11_GOAL, Sizes


def fig11_summary(rows: list[list[str]]) -> str:
    """Issue 12's Fig. 11 target on the dynamic horizon with the defaults: e_cur < 1e-3 within 2.0 s, and e_cur <
    1e-4 reached."""
    row = next(r for r in rows if r[0] == "dynamic (eq. 27)")
    t3 = None if row[2] == "-" else float(row[2])
    t4 = None if row[1] == "-" else float(row[1])
    fast = t3 is not None and t3 <= FIG11_DEADLINE_S
    why = ""
    if not fast and len(row) > 10 and "-" not in row[8:11]:  # where e_cur stood at the deadline, and why
        dist, l1, ori = float(row[8]), float(row[9]), float(row[10])
        band = row[3]
        why = (f" At 2.0 s the flange was {dist:.4g} mm from the goal"
               + (f" (inside the 1 mm / 0.01 rad band since {band} s)" if band != "-" and float(band) <= 2.0 else "")
               + f", but e_cur's position part, the L1 norm of that error, was {l1:.4g} mm and its orientation "
               f"part {ori:.3g}e-3: the threshold waits on the L1 norm ({l1 / dist:.3g} x the distance there), "
               f"and e_cur fell below 1e-3 {t3 - FIG11_DEADLINE_S:.3g} s later." if t3 is not None else "")
    return (f"simppi's target (dynamic horizon: e_cur < 1e-3 within 2.0 s, e_cur < 1e-4 reached): "
            f"{'met' if fast and t4 is not None else 'missed'}; e_cur < 1e-3 at "
            f"{'never' if t3 is None else f'{t3:g} s'}"
            + ("" if t3 is None or fast else f" ({t3 - FIG11_DEADLINE_S:.3g} s late)")
            + f", e_cur < 1e-4 {'not reached' if t4 is None else f'at {t4:g} s'}." + why)


def fig11(r: Runner, sz: Sizes) -> dict:
    """Fig. 11: dt2 = 0.02 s fixed, dynamic (eq. 27), 0.25 s fixed, over 10 s."""
    model = FR3()
    cases = (("dt2 = 0.02 s", ['horizon.mode="fixed"', "horizon.fixed_dt2_s=0.02"], "1.816"),
             ("dynamic (eq. 27)", [], "2.712"),
             ("dynamic (eq. 27), the paper's settings", list(PAPER_SETTINGS), "2.712"),
             ("dt2 = 0.25 s", ['horizon.mode="fixed"', "horizon.fixed_dt2_s=0.25"], "not converged (oscillates)"))
    rows, traces = [], {}
    fk = FrameKinematics(model)
    for label, extra, paper in cases:
        cfg = fr3(*extra, *sz.overrides)
        tr = r.run(label, cfg, model, constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
        last = tr.t_s >= tr.t_s[-1] - 2.0
        # eq. 26's two parts at the target's deadline (2.0 s; the last tick of a shorter run)
        k = int(np.searchsorted(tr.t_s, min(FIG11_DEADLINE_S, float(tr.t_s[-1]))))
        rot, pos = fk.pose(tr.q[k])
        rows.append([label, fmt(e_cur_time(tr, 1e-4)), fmt(e_cur_time(tr, 1e-3)), fmt(band_time(tr)), paper,
                     fmt(tr.pos_err[-1] * 1e3), fmt(tr.ori_err[-1]), fmt(np.std(tr.pos_err[last]) * 1e3),
                     fmt(tr.pos_err[k] * 1e3), fmt(float(np.abs(pos - FIG11_GOAL).sum()) * 1e3),
                     fmt(cfg.horizon.ori_weight * float(np.abs(DOWN_ROT - rot).sum()) * 1e3)])
        traces[label] = downsample(tr)
    return {
        "columns": ["dt2", "e_cur < 1e-4 at [s]", "e_cur < 1e-3 at [s]", "1 mm / 0.01 rad band at [s]",
                    "paper (e_cur < 1e-4) [s]", "final pos. error [mm]", "final ori. error [rad]",
                    "std of pos. error, last 2 s [mm]", "at 2.0 s: pos. error [mm]",
                    "at 2.0 s: e_cur's position part, L1 [mm]", "at 2.0 s: e_cur's orientation part [1e-3]"],
        "rows": rows, "traces": traces, "summary": fig11_summary(rows),
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s; defaults "
                  "(N = 128, K = 64 = 54 x 1 ms + 10 x dt2, eB1 = 0.6, eB2 = 0.0125, simppi's goal-time target, "
                  "informed samples, relative lambda, dt2 <= 0.1 s in the dynamic horizon) except dt2.",
                  "'the paper's settings': shared.config.PAPER_SETTINGS (lambda = 1, purely random samples, dt2 up "
                  "to 0.25 s, w_ori = 10), the method as the paper gives it.",
                  "The last three columns split e_cur (eq. 26) at the target's deadline, 2.0 s: the flange's "
                  "distance to the goal (L2, what the 1 mm band measures), e_cur's position part (the L1 norm of "
                  "the same error, up to sqrt(3) times the distance) and its orientation part gamma e_ori "
                  "(horizon.ori_weight times the entrywise rotation error)."],
        "plot": lambda f: plot_errors(f, traces, "e_cur (eq. 26)", "e_cur", "Fig. 11: dt2 variants", hline=1e-4),
    }

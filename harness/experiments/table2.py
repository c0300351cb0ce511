"""Table II: conventional against single-instance sampling on the 2-DoF planar arm (eq. 41-42).
"""

from __future__ import annotations

import numpy as np

from harness.closed_loop import first_time_below_for_good
from shared.arms.planar import PlanarArm, TABLE2_GOAL
from shared.config import planar_config
from .planar_rest import goal_q, rest_equilibrium
from .plots import plot_errors
from .runner import Runner, constant, downsample, fmt, solve_ms
from .sizes import Sizes


def table2(r: Runner, sz: Sizes) -> dict:
    """Table II: conventional multistep vs single-instance sampling on the planar arm, eq. 41-42; with the runs that
    say where the floor comes from: single-instance on the law's own model as the plant (harness.ideal_plant), both
    methods at sigma = 0.1, and eq. 25's noiseless rest offset in NumPy (harness.experiments.planar_rest)."""
    from harness.ideal_plant import IdealPlant

    model = PlanarArm()
    n, k = sz.extra["samples"], sz.extra["steps"]
    paper = {"conventional": (500_000, 9.53e-07), "single_instance": (10_000, 8.72e-08)}
    names = {"conventional": "Conventional (Algorithm 1)", "single_instance": "Proposed (single-instance)"}
    runs = [("conventional", 1.0, "MuJoCo"), ("single_instance", 1.0, "MuJoCo"), ("single_instance", 1.0, "ideal"),
            ("conventional", 0.1, "MuJoCo"), ("single_instance", 0.1, "MuJoCo")]
    rows, traces, offsets = [], {}, {}
    for method, sigma, plant in runs:
        cfg = planar_config([f'mppi.method="{method}"', f"mppi.samples={n}", f"mppi.steps={k}",
                             f"mppi.sigma=[{sigma!r}, {sigma!r}]", f"mppi.sigma_long=[{sigma!r}, {sigma!r}]"])
        label = f"{names[method]}, sigma {sigma:g}" + (", law's own model as plant" if plant == "ideal" else "")
        tr = r.run(label, cfg, model, constant(TABLE2_GOAL, np.eye(3)), sz.duration_s,
                   plant=IdealPlant(model, cfg.robot.period_s) if plant == "ideal" else None)
        t_conv = first_time_below_for_good(tr.t_s, tr.pos_err, 1e-4)
        window = (tr.t_s >= t_conv) & (tr.t_s < t_conv + 7.0) if t_conv is not None else np.zeros(len(tr.t_s), bool)
        avg = float(np.mean(tr.pos_err[window])) if window.any() else None
        span = float(window.sum() * cfg.robot.period_s)
        floor = float(np.median(tr.pos_err[-max(1, int(1.0 / cfg.robot.period_s)):]))
        last = tr.t_s >= tr.t_s[-1] - 7.0
        last7 = float(np.mean(tr.pos_err[last]))
        signed = tr.pos[last, :2] - tr.goal_pos[last, :2]
        offset = float(np.linalg.norm(signed.mean(axis=0)))  # the steady part of the error
        wander = float(np.sqrt(np.mean(np.sum((signed - signed.mean(axis=0)) ** 2, axis=1))))  # the rest, rms
        predicted = "-"
        if method == "single_instance" and plant == "MuJoCo":
            offsets[sigma] = rest_equilibrium(cfg, sigma)
            predicted = fmt(float(np.linalg.norm(offsets[sigma])))
        rows.append([label, n * cfg.mppi.control_steps * 2, paper[method][0], fmt(t_conv), fmt(avg), fmt(span, 3),
                     fmt(last7), fmt(floor), fmt(offset), fmt(wander), predicted,
                     fmt(float(np.nanmedian(tr.ess[last]))), fmt(paper[method][1]), fmt(solve_ms(tr))])
        traces[label] = downsample(tr)
    fine = planar_config([f"mppi.steps={k}", "mppi.dt1_s=0.001", "robot.period_s=0.001",
                          "horizon.fixed_dt2_s=0.001", "robot.watchdog_ms=5.0"])
    fine_offsets = {sigma: float(np.linalg.norm(rest_equilibrium(fine, sigma))) for sigma in (1.0, 0.1)}
    summary = table2_summary(rows, fine_offsets)
    return {
        "columns": ["run", "total samples N x K x P (ours)", "paper", "converged (< 0.1 mm) at [s]",
                    "avg. error after convergence [m]", "averaged over [s]", "avg. error, last 7 s [m]",
                    "median error, last 1 s [m]", "steady offset, last 7 s [m]", "wander about it, rms [m]",
                    "eq. 25's noiseless rest offset (NumPy) [m]", "median ESS, last 7 s",
                    "paper avg. error [m]", "mean solve [ms]"],
        "rows": rows, "traces": traces,
        "summary": summary,
        "setup": [f"2-DoF planar arm (shared/arms/planar.py: rods 0.5 m / 2 kg and 0.4 m / 1 kg, MuJoCo plant, "
                  f"Pinocchio dynamics), from q = (0, pi/2) (tip (0.5, 0.4)) to the tip goal {TABLE2_GOAL[:2]}.",
                  f"N = {n}, K = {k}, P = 2; cost eq. 41-42 (cost.tracking.form = \"eq41\": Q1 = 100 per step, "
                  "Q2 = 10000 at the last step, R = 1 as mppi.control_cost through eq. 24), lambda = 1, no "
                  "discount, every other cost term off. sigma (the spread of the sampled accelerations, per joint "
                  "[rad/s^2]) is ours, the paper gives none: 1 (the default, PLANAR_DEFAULTS) and 0.1 for both "
                  "methods.",
                  "The paper gives no rate or time step for the arm: ours is 10 ms for both the loop (100 Hz) and "
                  "the prediction steps (a 0.5 s horizon).",
                  "Convergence: the tip error stays below 0.1 mm from then on; the average is over the 7 s after "
                  "(or what the run has left, column 'averaged over'); 'last 7 s' averages the run's last 7 s, "
                  "converged or not. 'Steady offset' is the length of the mean of the signed tip error (x, y) over "
                  "the last 7 s, 'wander' the rms of the signed error about that mean.",
                  "'Law's own model as plant': harness.ideal_plant.IdealPlant instead of MuJoCo."],
        "plot": lambda ax_fig: plot_errors(ax_fig, traces, "position error [m]", "pos_err", "Table II: planar arm"),
    }

def table2_summary(rows: list[list[str]], fine_offsets: dict[float, float]) -> str:
    """Table II's verdict and where its floor comes from, computed from the table's own rows (as shown) and eq. 25's
    NumPy rest offset with 1 ms steps (``fine_offsets``: sigma -> [m])."""
    by_label = {row[0]: row for row in rows}

    def num(text: str) -> float | None:
        return None if text == "-" else float(text)

    def run(method: str, sigma: float, plant: str = "MuJoCo") -> list[str]:
        names = {"conventional": "Conventional (Algorithm 1)", "single_instance": "Proposed (single-instance)"}
        return by_label[f"{names[method]}, sigma {sigma:g}" + (", law's own model as plant" if plant == "ideal"
                                                                 else "")]

    # issue 12's target: single-instance <= 1e-7 m after convergence and >= 10x below conventional
    target, met = [], False
    for sigma in (1.0, 0.1):
        (si_avg, si_last), (cv_avg, cv_last) = ((num(run(m, sigma)[4]), num(run(m, sigma)[6]))
                                                for m in ("single_instance", "conventional"))
        si_txt = (f"{fmt(si_avg)} m after convergence ({fmt(si_avg / 1e-7, 3)} x 1e-7)" if si_avg is not None
                  else f"never below 0.1 mm for good, {fmt(si_last)} m over the last 7 s")
        ratio = (f"conventional / single-instance {fmt(cv_avg / si_avg, 3)} after convergence"
                 if si_avg is not None and cv_avg is not None else
                 f"conventional / single-instance {fmt(cv_last / si_last, 3)} over the last 7 s"
                 + ("" if cv_avg is not None else " (conventional never below 0.1 mm for good)"))
        target.append(f"sigma {sigma:g}: single-instance {si_txt}; {ratio}")
        met = met or (si_avg is not None and si_avg <= 1e-7 and (cv_avg is None or cv_avg >= 10 * si_avg))
    ideal, real = num(run("single_instance", 1.0, "ideal")[6]), num(run("single_instance", 1.0)[6])
    floor_source = (f"the run on the law's own model (Pinocchio forward dynamics, exact integration: no damping, "
                    f"armature, friction or integrator mismatch) averages {fmt(ideal)} m over the last 7 s, the MuJoCo "
                    f"run {fmt(real)} m: " + ("the plant does not set the floor" if ideal >= 0.8 * real else
                                              f"the plant accounts for {100 * (1 - ideal / real):.0f} % of it"))
    ratios = {sg: num(run("single_instance", sg)[9]) / max(num(run("single_instance", sg)[8]), 1e-300)
              for sg in (1.0, 0.1)}
    ratio_txt = f"{fmt(ratios[1.0], 3)} at sigma 1 and {fmt(ratios[0.1], 3)} at sigma 0.1"
    rest = {sg: run("single_instance", sg)[10] for sg in (1.0, 0.1)}
    settle_txt = ("At sigma = 0.1 conventional sampling did not settle below 0.1 mm within the run."
                  if num(run("conventional", 0.1)[3]) is None
                  else "At sigma = 0.1 conventional sampling settled below 0.1 mm within the run.")
    return (
        "simppi's target (single-instance <= 1e-7 m after convergence and >= 10x below conventional): "
        + ("met" if met else "NOT met") + ". " + "; ".join(target) + ". "
        f"Where the floor comes from: {floor_source}. The floor is eq. 25 with the paper's lambda = 1: (1) a "
        "steady offset, eq. 25's weighted mean of the samples is not the minimiser of their cost, because the "
        "forward kinematics is curved over the spread of the weights, so u* is zero (the arm at rest) only off "
        "the goal; the NumPy column is that rest point of a noiseless eq. 25 (the mean over the prior times "
        "exp(-S / lambda) on a grid; zero to rounding if the kinematics is linearised): "
        f"{rest[1.0]} m at sigma 1 and {rest[0.1]} "
        "m at sigma 0.1; (2) the sampling noise of the weighted mean (the 'wander' column): wander / steady "
        f"offset of single-instance {ratio_txt}. {settle_txt} The offset depends on the step: with 1 ms steps "
        f"(a 50 ms horizon, the weights nearly flat) the same NumPy rest offset is {fmt(fine_offsets[1.0])} m "
        f"at sigma 1 and {fmt(fine_offsets[0.1])} m at sigma 0.1 (the closed loop with 1 ms steps is not run "
        "here: a 17 s run at 1 kHz is 10 times the solves of this table). "
        f"Goal joint angles {np.round(goal_q(), 4).tolist()} rad.")

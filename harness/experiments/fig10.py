"""Fig. 10: tracking cubic-spline pose references.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harness.closed_loop import null_space_speed
from harness.reference_trajectory import CubicPoseReference
from robot_side.tracking import FrameKinematics
from shared.arms.fr3 import READY_Q, FR3
from .plots import plot_pos_ori
from .runner import Runner, downsample, fmt, fr3
from .sizes import DOWN_ROT, FIG11_GOAL, Sizes


FIG10_TARGETS = {2.0: (0.001, 0.002), 3.0: (0.0005, 0.001), 6.0: (0.0002, 0.0005)}  # issue 12: [m], [rad]


class Fig10Case(NamedTuple):
    """One row's run: its discount, the reference's duration, whether the goal's velocity was sent, whether it is
    the defaults' row (eq. 29 about the goal) or one with eq. 29 off."""

    gamma: float
    duration_s: float
    moving: bool
    defaults: bool


def fig10_summary(rows: list[list[str]], cases: list[Fig10Case]) -> str:
    """Issue 12's Fig. 10 targets (average position / orientation error over the reference), judged on the rows of
    the defaults (the other rows with the goal's velocity for comparison): met or missed, by how much, and for a
    miss where its error comes from (the last quarter's share, the null-space speed against eq. 29 off: the row of
    the same duration and discount with eq. 29 off, found by its case). ``cases[i]`` is ``rows[i]``'s run."""
    verdicts, others = [], []
    for row, case in zip(rows, cases, strict=True):
        if not case.moving or case.duration_s not in FIG10_TARGETS:
            continue
        label, dur = row[0], case.duration_s
        tp, to = FIG10_TARGETS[dur]
        pos, ori = float(row[1]), float(row[3])
        verdict = "met" if pos <= tp and ori <= to else "missed"
        text = (f"{label}: {verdict} ({pos * 1e3:.4g} mm against {tp * 1e3:g}, {ori * 1e3:.4g} mrad against "
                f"{to * 1e3:g}; {max(pos / tp, ori / to):.3g} x the target at most)")
        if case.defaults and verdict == "missed" and len(row) > 11 and row[9] != "-":
            quarter = float(row[9])
            text += (f". Where: the last quarter of the reference, where it slows to rest, averages "
                     f"{quarter * 1e3:.4g} mm, {quarter / 4 / pos * 100:.3g} % of the run's mean")
            off = next((r for r, c in zip(rows, cases, strict=True)
                        if c == case._replace(defaults=False)), None)
            if off is not None and len(off) > 11:
                text += (f"; null-space joint speed {float(row[10]):.3g} rad/s against {float(off[10]):.3g} with "
                         f"eq. 29 off ({float(off[1]) * 1e3:.4g} mm there)")
        (verdicts if case.defaults else others).append(text)
    head = ("simppi's targets (average position / orientation error <= 1.0 / 2, 0.5 / 1, 0.2 / 0.5 mm / mrad "
            "for the 2 / 3 / 6 s references)")
    if not verdicts and not others:
        return head + ": no row is a 2, 3 or 6 s reference."
    return (head + ", on the defaults: " + ("; ".join(verdicts) or "no such row") + "."
            + (" For comparison, with eq. 29 off: " + "; ".join(others) + "." if others else ""))


def fig10(r: Runner, sz: Sizes) -> dict:
    """Fig. 10: tracking cubic-spline references of 2, 3 and 6 s to the Fig. 11 target, gamma = 0.85 with eq. 29
    off and the defaults (gamma = 0.99, eq. 29 about the goal's velocity); the goal of each solve is the reference
    now with its velocity (cost.tracking.lookahead_s), and for comparison the reference now alone (static_goal
    durations: no velocity, each tick's goal a point at rest; eq. 29 off)."""
    model = FR3()
    rot0, pos0 = FrameKinematics(model).pose(np.asarray(READY_Q))
    paper = {2.0: (0.001, 0.002), 3.0: (0.0005, 0.001), 6.0: (0.0002, 0.0005)}
    rows, traces = [], {}
    default_gamma = fr3().mppi.discount
    # (gamma, duration, the goal's velocity sent, the defaults); the defaults' rows decide the targets
    cases = [Fig10Case(g, d, True, False) for g in sz.extra["discounts"] for d in sz.extra["durations"]]
    cases += [Fig10Case(default_gamma, d, True, True) for d in sz.extra["durations"]]
    cases += [Fig10Case(g, d, False, False) for g in sz.extra["discounts"] for d in sz.extra.get("static_goal", ())]
    for gamma, dur, moving, defaults in cases:
        ref = CubicPoseReference(pos0.copy(), rot0.copy(), FIG11_GOAL, DOWN_ROT, dur)
        if defaults:  # eq. 29 on, about the goal's velocity
            cfg = fr3(*sz.overrides)
            label = f"{dur:g} s reference, defaults (gamma = {gamma:g}, damping about the goal)"
        else:  # eq. 29 about 0 acts whenever e_cur <= b3, which a tracked reference keeps true all along: off
            cfg = fr3(f"mppi.discount={gamma!r}", "cost.damping.enabled=false", *sz.overrides)
            label = f"{dur:g} s reference, gamma = {gamma:g}, damping off" + (
                "" if moving else ", goal without velocity")
        tr = r.run(label, cfg, model, ref, dur + sz.extra["hold_s"], send_velocity=moving)
        during = tr.t_s <= dur
        p = paper.get(dur, (None, None)) if gamma == 0.85 else (None, None)
        last_quarter = during & (tr.t_s > 0.75 * dur)
        rows.append([label, fmt(np.mean(tr.pos_err[during])), fmt(p[0]), fmt(np.mean(tr.ori_err[during])),
                     fmt(p[1]), fmt(np.max(tr.pos_err[during])), fmt(np.max(tr.ori_err[during])),
                     fmt(tr.pos_err[-1]), fmt(tr.ori_err[-1]), fmt(np.mean(tr.pos_err[last_quarter])),
                     fmt(null_space_speed(model, tr, during)),
                     fmt(float(np.max(np.abs(tr.q[during] - tr.q[0]), initial=0.0)))])
        traces[label] = downsample(tr)
    lookahead = fr3().cost.tracking.lookahead_s
    return {
        "columns": ["reference", "avg. pos. error [m]", "paper [m]", "avg. ori. error [rad]", "paper [rad]",
                    "max pos. error [m]", "max ori. error [rad]", "pos. error at the end [m]",
                    "ori. error at the end [rad]", "avg. pos. error, last quarter [m]",
                    "mean null-space joint speed [rad/s]", "largest joint travel [rad]"],
        "rows": rows, "traces": traces, "summary": fig10_summary(rows, cases),
        "setup": ["FR3 from the ready pose along the reference (harness/reference_trajectory.py: position cubic "
                  "in time, rotation along the geodesic with the same cubic scaling, zero velocity at both ends) "
                  "to [0.65, 0.1, 0.65], (0, 1, 0, 0); the rotation to turn is 0.785 rad.",
                  "How the reference enters the cost (the paper does not say): each tick streams the reference "
                  "at that tick's time with its velocity (the state's goal_vel, linear and angular), and the "
                  "solver costs prediction step k against the goal extrapolated min(t_k, "
                  f"cost.tracking.lookahead_s = {lookahead:g} s) ahead along that velocity. The rows 'goal "
                  "without velocity' send the reference point alone (the goal of every step is where the "
                  "reference is now), as before goal_vel existed: the arm then trails the reference.",
                  "With the defaults a moving goal gets no goal-time target, guide term or informed samples "
                  "(mppi.goal_ik.moving_goal_guide = false): those rows are random samples while the reference moves.",
                  "Rows 'defaults': simppi's defaults (N = 128, K = 64, dynamic horizon, gamma = 0.99), with "
                  "eq. 29's damping about the goal's velocity (cost.damping.about_goal, not in the paper: it damps "
                  "dtheta - J^+ goal_vel, the joint velocity beyond the damped minimum-norm one that carries the "
                  "flange with the reference). Rows 'damping off': the defaults but gamma = 0.85 (the paper's) or "
                  "0.99 and eq. 29 off; eq. 29 as written (about 0) acts whenever e_cur <= b3, which tracking keeps "
                  "true all along, and resists the motion the reference needs (dev, 3 s reference, gamma = 0.85: "
                  "4.507 mm average error with eq. 29 about 0, 0.531 mm with it off, 0.3907 mm about the goal).",
                  "Null-space joint speed: the mean of |(I - J^+ J) dq| during the reference (every 10th tick, J "
                  "the flange's Jacobian, Pinocchio), the FR3's self-motion, which moves no part of the pose; "
                  "largest joint travel: max over joints and ticks of |q - q_start|.",
                  f"Errors are averaged over the reference's duration against the reference; the run then holds "
                  f"the end pose for {sz.extra['hold_s']:g} s."],
        "plot": lambda f: plot_pos_ori(f, traces, "Fig. 10: tracking cubic references (error to the reference)"),
    }

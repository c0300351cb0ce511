"""A run's summary in a few lines of words (simppi-robot's default output, and the loopback's): each goal reached
or not, in what time, its final error, what went wrong if anything. The figures behind it: ``--verbose``; each term:
docs/glossary.md. Nothing here runs during the loop: it reads the summary dict at the end."""

from __future__ import annotations

NOTHING_WRONG = "nothing went wrong: no brake, no joint past a limit, no contact, no rejected message"
FIGURES_HINT = "(every figure: --verbose; the terms: docs/glossary.md)"


def band_words(s: dict) -> str:
    """What "reached" meant in run summary ``s``: "1 mm / 0.01 rad for 0.5 s" (the tracker's band and dwell, as the
    robot recorded them; the tracker's defaults for a summary written before the field)."""
    from robot_side.tracking import DWELL_S, ORI_BAND_RAD, POS_BAND_M

    b = s.get("reached_band") or {"pos_m": POS_BAND_M, "ori_rad": ORI_BAND_RAD, "dwell_s": DWELL_S}
    return f"{b['pos_m'] * 1e3:g} mm / {b['ori_rad']:g} rad for {b['dwell_s']:g} s"


def stay(g: dict) -> str:
    """A goal not reached but in the band at its end: for how long (shorter than the dwell); else nothing."""
    return (f", in the band for the last {g['settled_for_s']:.3f} s only" if not g["converged"]
            and g.get("settled_for_s") is not None else "")


def goal_lines(s: dict) -> list[str]:
    """One line per goal: "goal 0 at (x, y, z): reached in T s; final error E mm / A rad" (reached: settled, in the
    band for the dwell up to the goal's end), or not reached (the band, how long it was in it at the end), or never
    active."""
    lines = []
    for i, g in enumerate(s["goals"]):
        pos = ", ".join(f"{v:.3f}" for v in g["position"])
        if g["final_pos_err_m"] is None:
            lines.append(f"goal {i} at ({pos}): never active (the run ended before its time)")
            continue
        err = f"final error {g['final_pos_err_m'] * 1e3:.3f} mm / {g['final_ori_err_rad']:.4f} rad"
        lines.append(f"goal {i} at ({pos}): " + (f"reached in {g['convergence_time_s']:.3f} s; {err}"
                                                  if g["converged"] else f"not reached ({band_words(s)}){stay(g)}; "
                                                                         f"{err}"))
    return lines


def went_wrong(s: dict) -> list[str]:
    """What went wrong in a robot run summary ``s``, each in words ("2 watchdog brakes"); empty if nothing. Deadline
    misses count in realtime only (a lockstep tick always waits for its own command). ``robot_exit_code`` (set by
    the loopback) other than 0 or 3 (3: a safety event, listed already) is named too."""
    r = s["robot"]
    wrong = [f"{n} {text}" for n, text in (
        (r["brake_events"], "watchdog brakes"), (r.get("contact_brakes", 0), "contact brakes"),
        (r.get("self_brakes", 0), "self-distance brakes"),
        (s["joint_limit_violations"], "ticks past a joint limit"), (s.get("contact_ticks", 0), "self-contact ticks"),
        (s.get("obstacle_contact_ticks", 0), "arm-obstacle contact ticks"), (r["rejected"], "rejected messages"),
        (r["deadline_misses"] if s["mode"] == "realtime" else 0, "deadline misses"),
    ) if n]
    if s.get("aborted"):
        wrong.append(f"aborted: {s['aborted']}")
    if s.get("robot_exit_code", 0) not in (0, 3):
        wrong.append(f"the robot's exit status {s['robot_exit_code']} (docs/safety.md, 'Exit status')")
    return wrong


def wrong_line(s: dict) -> str:
    wrong = went_wrong(s)
    return "went wrong: " + "; ".join(wrong) if wrong else NOTHING_WRONG


def robot_short_summary(s: dict) -> str:
    """simppi-robot's default summary: the run, in realtime how fast the solver answered, each goal, what went
    wrong."""
    r = s["robot"]
    lines = [f"simppi-robot: {s['mode']} run of {s['duration_s']:.3f} s ({r['ticks']} ticks) in {r['wall_s']:.1f} s "
             "wall"]
    rtt = r.get("rtt_us") or {}
    if s["mode"] == "realtime" and rtt.get("count"):
        lines.append(f"  the solver answered in {rtt['p50'] / 1e3:.2f} ms (round trip p50, ~{1e6 / rtt['p50']:.0f} "
                     f"Hz); scheme {r['scheme']}, {r['deadline_misses']} deadline misses of {r['ticks']} ticks")
    lines += ["  " + line for line in goal_lines(s)]
    lines += ["  " + wrong_line(s), "  " + FIGURES_HINT]
    return "\n".join(lines)

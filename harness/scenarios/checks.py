"""The scenarios' check kinds: each a pass line (``passed`` True / False) or a reported one (``passed`` None),
named in a scene file's ``[[check]]`` table by ``kind``, with its parameters beside it (docs/scenarios.md, "Adding
a scenario"). Each kind is a function ``(run, **parameters) -> Check | list[Check]``; ``run`` holds the summary,
the per-tick trace, the run's configuration and the scenario. The band (1 mm / 0.01 rad) and the dwell are the
robot's own (robot_side.tracking: POS_BAND_M, ORI_BAND_RAD, DWELL_S).
"""

from __future__ import annotations

import inspect
import math
from typing import Callable, NamedTuple

import numpy as np

from harness.loopback import stay
import harness.scenarios.geometry as geo
from robot_side.tracking import DWELL_S, ORI_BAND_RAD, POS_BAND_M
from shared.config import Config
from shared.errors import ConfigError

BAND = f"{POS_BAND_M * 1e3:g} mm / {ORI_BAND_RAD:g} rad"


class Check(NamedTuple):
    name: str
    passed: bool | None  # None: reported, not a pass criterion
    detail: str
    kind: str = ""  # the scene's [[check]] kind that made it (set by run_checks)


class Run(NamedTuple):
    summary: dict
    trace: dict
    cfg: Config
    scenario: object  # harness.scenarios.scene.Scenario

    @property
    def robot(self) -> str:
        return self.scenario.robot


CHECKS: dict[str, Callable] = {}


def kind(fn: Callable) -> Callable:
    CHECKS[fn.__name__.removeprefix("check_")] = fn
    return fn


def check_params(spec: dict, where: str) -> dict:
    """The parameters of a [[check]] table (less ``kind``), checked against its kind's signature."""
    fn = CHECKS[spec["kind"]]
    allowed = [n for n in inspect.signature(fn).parameters if n != "run"]
    params = {k: v for k, v in spec.items() if k != "kind"}
    for k in params:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}", params[k], f"a parameter of check kind {spec['kind']!r}: "
                              f"{allowed or 'none'}")
    return params


def run_checks(run: Run) -> list[Check]:
    out: list[Check] = []
    for spec in run.scenario.checks:
        got = CHECKS[spec["kind"]](run, **check_params(spec, spec["kind"]))
        out += [c._replace(kind=spec["kind"]) for c in (got if isinstance(got, list) else [got])]
    return out


def _limit_margin(run: Run) -> float:
    from shared.arms import build_arm

    lim = build_arm(run.cfg.model).limits
    q = run.trace["q"]
    return float(np.min(np.minimum(q - lim.lower_rad, lim.upper_rad - q)))


# -- joints --------------------------------------------------------------------------------------------------------

@kind
def check_joint_limits(run: Run) -> Check:
    """No joint ever outside its limit (the closest approach reported)."""
    v = run.summary["joint_limit_violations"]
    return Check("no joint outside its limit", v == 0,
                 f"{v} ticks outside; closest approach {_limit_margin(run):.4f} rad")


@kind
def check_guard_margin(run: Run, factor: float = 2.0) -> Check:
    """No joint closer to its limit than ``factor`` times the joint guard's margin: the guard alone stops a joint
    at its margin (safety.guard_margin_rad), so staying beyond twice that is eq. 31-33's work."""
    margin, guard = _limit_margin(run), run.cfg.safety.guard_margin_rad
    return Check(f"closest approach beyond twice the guard's margin ({factor * guard:g} rad)" if factor == 2.0 else
                 f"closest approach beyond {factor:g} x the guard's margin ({factor * guard:g} rad)",
                 margin > factor * guard, f"{margin:.4f} rad")


@kind
def check_guard_ticks(run: Run) -> Check:
    """Reported: the ticks on which the joint guard held a joint back (geometry.position_guard_ticks)."""
    held = geo.position_guard_ticks(run.trace, run.cfg)
    return Check("ticks on which the joint guard held a joint back from its limit", None,
                 f"{held} of {len(run.trace['q'])} (its position bound replayed on the trace; the envelope counted "
                 f"{run.summary['robot']['safety']['guard_ticks']} guard ticks, speed cap included)")


@kind
def check_final_yaw(run: Run, max_rad: float = 0.05, commanded: str = "") -> Check:
    """The final yaw error (the goals' yaw_rad about the start) within ``max_rad``."""
    want, measured = geo.commanded_and_measured_yaw(run.scenario, run.trace)
    err = float(np.angle(np.exp(1j * (want[-1] - measured[-1]))))
    return Check(f"final yaw error <= {max_rad:g} rad", abs(err) <= max_rad,
                 f"{err:+.4f} rad after {commanded} commanded")


@kind
def check_yaw_travelled(run: Run) -> Check:
    """Reported: how far the measured yaw went, against the last goal's yaw_rad."""
    _, measured = geo.commanded_and_measured_yaw(run.scenario, run.trace)
    total = float(run.scenario.goal_specs[-1]["yaw_rad"])
    same = total - 2 * math.pi * math.ceil(total / (2 * math.pi) - 0.5)
    return Check("yaw travelled", None, f"measured yaw went {measured[-1] - measured[0]:+.3f} rad (commanded "
                                        f"{total:+.3f}, the same orientation as {same:+.3f})")


# -- manipulability, self-contact, link distances ------------------------------------------------------------------

@kind
def check_manipulability(run: Run, min: float = 0.02) -> Check:  # noqa: A002 (the scene file's word)
    m = run.summary["min_manipulability"]
    return Check(f"manipulability >= {min:g} at every tick", m >= min, f"minimum {m:.4f}")


@kind
def check_no_self_contact(run: Run) -> Check:
    s = run.summary
    return Check("no contact between robot links at any tick", s["contact_ticks"] == 0,
                 f"{s['contact_ticks']} ticks with contacts (most at once {s['max_contacts']})")


@kind
def check_link_distance(run: Run, every: int = 20, positive: bool = False) -> Check:
    """The closest exact link distance (shared.self_collision.CollisionChecker) at every ``every``-th tick:
    reported, or with ``positive`` a pass line (> 0 at every tick)."""
    t, dist = geo.min_link_distances(run.trace, every, run.robot)
    if positive:
        k = int(np.argmin(dist))
        return Check("closest exact link distance > 0 at every tick", bool(dist.min() > 0.0),
                     f"{dist.min() * 1e3:.1f} mm (t = {t[k]:.3f} s)")
    return Check(f"closest exact link distance (every {every}th tick)", None, f"{dist.min() * 1e3:.1f} mm")


@kind
def check_final_link_distance(run: Run, every: int = 1) -> Check:
    _, dist = geo.min_link_distances(run.trace, every, run.robot)
    return Check("final exact link distance", None, f"{dist[-1] * 1e3:.1f} mm")


# -- goals -----------------------------------------------------------------------------------------------------------

NEVER_ACTIVE = "never active (the run ended before its time)"


def final_errors(g: dict, digits: int = 3, prefix: str = "") -> str:
    """A goal's final errors as the check lines print them (after ``prefix``), or that it never became active (a
    run shortened with --duration ends before a later goal's time: the tracker has no error for it)."""
    if g["final_pos_err_m"] is None:
        return NEVER_ACTIVE
    return f"{prefix}{g['final_pos_err_m'] * 1e3:.{digits}f} mm / {g['final_ori_err_rad']:.4f} rad"


@kind
def check_final_distance(run: Run, goal: int = 0, from_start: bool = False) -> Check:
    """Reported: the final distance to goal ``goal`` (and with ``from_start`` the position error at the start)."""
    g = run.summary["goals"][goal]
    start = f" (from {float(run.trace['pos_err'][0]) * 1e3:.1f} mm at the start)" if from_start else ""
    return Check("final distance to the goal", None, final_errors(g, 1) + start)


@kind
def check_final_error(run: Run, goal: int = 0) -> Check:
    g = run.summary["goals"][goal]
    return Check("final error", None, final_errors(g))


@kind
def check_final_orientation_error(run: Run, goal: int = 0) -> Check:
    err = run.summary["goals"][goal]["final_ori_err_rad"]
    return Check("final orientation error", None, NEVER_ACTIVE if err is None else f"{err:.4f} rad")


@kind
def check_goal_reached(run: Run, goal: int = 0) -> Check:
    """Goal ``goal`` reached: in the band, settled (the summary's ``converged``)."""
    g = run.summary["goals"][goal]
    return Check(f"goal reached ({BAND}, settled {DWELL_S:g} s)", g["converged"],
                 (f"in {g['convergence_time_s']:.3f} s" if g["converged"] else "not reached" + stay(g))
                 + ", " + final_errors(g, prefix="final "))


@kind
def check_goal_back(run: Run, goal: int = 1) -> Check:
    """Back at goal ``goal`` (a later one, after one the arm was not meant to reach): settled in the band."""
    g = run.summary["goals"][goal]
    return Check(f"back within {BAND} (settled {DWELL_S:g} s)", g["converged"],
                 final_errors(g, prefix="final ") + (f", in {g['convergence_time_s']:.3f} s" if g["converged"] else
                                                     stay(g)))


@kind
def check_closest_approach(run: Run, goal: int = 0) -> Check:
    """Reported: the smallest position error while goal ``goal`` was active (an unreachable target's)."""
    closest = float(np.min(run.trace["pos_err"][run.trace["goal"] == goal]))
    return Check("closest approach to the unreachable target", None, f"{closest:.3f} m")


@kind
def check_each_goal_converges(run: Run) -> list[Check]:
    """Every goal converges (settled in the band), one line each."""
    return [Check(f"goal {i + 1} {tuple(g['position'])} converges (settled {DWELL_S:g} s)", g["converged"],
                  (f"in {g['convergence_time_s']:.3f} s" if g["converged"] else "not converged" + stay(g))
                  + ", " + final_errors(g, prefix="final "))
            for i, g in enumerate(run.summary["goals"])]


@kind
def check_spare_time(run: Run, spare_s: float = 1.0) -> Check:
    """Reported (simppi's Fig. 12 target, not a pass criterion): each goal converged with >= ``spare_s`` of its
    hold to spare; per goal, when the flange first came within 1 cm (the travel) and how long it then took into
    the band for good (the settling), from the trace."""
    t, goal, pos_err = run.trace["t_s"], run.trace["goal"], run.trace["pos_err"]
    parts, ok = [], True
    for i, g in enumerate(run.summary["goals"]):
        mine = goal == i
        if not mine.any():
            continue
        t0 = float(t[mine][0])
        hold = float(t[mine][-1]) - t0 + (float(t[1] - t[0]) if len(t) > 1 else 0.0)  # until the next goal
        near = np.flatnonzero(pos_err[mine] < 0.01)
        travel = float(t[mine][near[0]]) - t0 if near.size else None
        done = g["convergence_time_s"] if g["converged"] else None
        spare = None if done is None else hold - done
        ok = ok and spare is not None and spare >= spare_s
        parts.append(f"goal {i + 1}: " + ("not converged" if done is None else f"{spare:.3f} s to spare")
                     + (f" (within 1 cm after {travel:.3f} s, then {done - travel:.3f} s into the band)"
                        if travel is not None and done is not None else ""))
    return Check(f"simppi's target: every goal converged with >= {spare_s:g} s of its hold to spare",
                 None, ("met" if ok else "missed") + "; " + "; ".join(parts))


# -- obstacles -------------------------------------------------------------------------------------------------------

@kind
def check_no_obstacle_contact(run: Run) -> Check:
    s = run.summary
    return Check("no contact between the arm and an obstacle at any tick", s["obstacle_contact_ticks"] == 0,
                 f"{s['obstacle_contact_ticks']} ticks with contacts (most at once {s['max_obstacle_contacts']})")


@kind
def check_clearance(run: Run, every: int = 1) -> Check:
    """The link spheres clear of every obstacle (clearance >= 0) at every ``every``-th tick and the last."""
    scene = run.scenario.scene
    t, d = geo.trace_clearance(scene, run.trace, run.robot, every)
    k, o = np.unravel_index(np.argmin(d), d.shape)
    return Check("link spheres clear of every obstacle (clearance >= 0 at every tick)", bool(d.min() >= 0.0),
                 f"smallest {d.min() * 1e3:.1f} mm (obstacle id {scene[o]['id']}, t = {t[k]:.3f} s)")


@kind
def check_final_clearance(run: Run) -> Check:
    _, d = geo.trace_clearance(run.scenario.scene, run.trace, run.robot)
    return Check("final clearance of the link spheres", None, f"{float(d[-1].min()) * 1e3:.1f} mm")


@kind
def check_straight_line(run: Run) -> Check:
    """Reported: the straight joint line from the start to where the arm ended: whether the way it took was a
    detour (the straight line collides) or not."""
    d = geo.straight_line_clearance(run.scenario.scene, run.trace["q"][0], run.trace["q"][-1], robot=run.robot)
    return Check("straight joint line from the start to the final q (a detour when < 0)", None,
                 f"smallest clearance {d * 1e3:.1f} mm")


@kind
def check_back_at_goal(run: Run, last_s: float = 1.0) -> Check:
    """Within the band (<=) over the last ``last_s`` of the run: back at the goal after an obstacle passed."""
    t = run.trace["t_s"]
    after = t >= t[-1] - last_s
    pos, ori = float(run.trace["pos_err"][after].max()), float(run.trace["ori_err"][after].max())
    return Check(f"back at the goal after the sphere passed (the last {last_s:g} s within {BAND})",
                 pos <= POS_BAND_M and ori <= ORI_BAND_RAD,
                 f"worst {pos * 1e3:.3f} mm / {ori:.4f} rad over the last {last_s:g} s")


@kind
def check_excursion(run: Run, after_s: float = 0.0) -> Check:
    """Reported: the largest position error after ``after_s`` (from when the arm holds the goal)."""
    after = run.trace["pos_err"][run.trace["t_s"] > after_s]
    return Check("largest excursion from the goal while the sphere passed", None,
                 f"{float(after.max()) * 1e3:.1f} mm" if after.size else f"none: the run ended by {after_s:g} s")


@kind
def check_at_rest(run: Run, speed_rad_s: float = 0.05, last_s: float = 0.5) -> Check:
    """Every joint slower than ``speed_rad_s`` over the last ``last_s``."""
    t = run.trace["t_s"]
    speed = float(np.abs(run.trace["dq"][t >= t[-1] - last_s]).max())
    return Check(f"at rest at the end (every joint below {speed_rad_s} rad/s over the last {last_s:g} s)",
                 speed < speed_rad_s, f"fastest {speed:.4f} rad/s")


@kind
def check_nearest_safe_pose(run: Run, goal: int = 0, step_m: float = geo.SAFE_SEARCH_STEP_M) -> Check:
    """At the nearest safe pose: d_safe is the closest the flange comes to the goal in any pose that keeps the
    goal's orientation and every link sphere at least the collision cost's margin from the obstacles
    (geometry.nearest_safe_distance, searched in ``step_m`` steps from where the arm started and where it ended).
    The arm is at the nearest safe pose when it stopped within one search step of d_safe: it neither went in nor
    stopped short (with the contact, clearance and at-rest lines: clear and stopped)."""
    trace, g, target = run.trace, run.summary["goals"][goal], run.scenario.goals[goal]
    if g["final_pos_err_m"] is None:
        return Check("nearest safe pose: final position error <= d_safe + one search step", False, NEVER_ACTIVE)
    margin = run.cfg.cost.collision.margin_m
    d_safe, _ = geo.nearest_safe_distance(run.scenario.scene, target["position"], target["quaternion"],
                                          [trace["q"][0], trace["q"][-1]], step_m=step_m, restarts=0,
                                          clearance_m=margin, robot=run.robot, cfg=run.cfg)
    err = g["final_pos_err_m"]
    return Check("nearest safe pose: final position error <= d_safe + one search step", bool(err <= d_safe + step_m),
                 f"{err * 1e3:.1f} mm; d_safe {d_safe * 1e3:.0f} mm (the closest pose with the goal's orientation "
                 f"and every link sphere {margin * 1e3:g} mm clear, {step_m * 1e3:g} mm steps)")


@kind
def check_nearest_free_pose(run: Run, goal: int = 0, step_m: float = geo.SAFE_SEARCH_STEP_M) -> Check:
    """Reported: the nearest pose with the goal's orientation that the self-collision network calls free
    (geometry.nearest_safe_distance without obstacles)."""
    trace, target = run.trace, run.scenario.goals[goal]
    d_free, _ = geo.nearest_safe_distance([], target["position"], target["quaternion"],
                                          [trace["q"][0], trace["q"][-1]], step_m=step_m, restarts=0,
                                          robot=run.robot, cfg=run.cfg)
    return Check("nearest pose with the goal's orientation that the network calls free", None,
                 f"{d_free * 1e3:.0f} mm from the goal ({step_m * 1e3:g} mm steps, nearest_safe_distance "
                 "without obstacles)")

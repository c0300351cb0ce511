"""``simppi-report RUN [--out DIR] [--field NAME ...]``: a recording (``--record``) as PNG plots and a text summary.

Plots: position and orientation error over time (goal switches marked), dt2 and the horizon length, histograms of
the robot's round-trip time and the solver's solve time, deadline misses (and braking) over time, and each
``--field`` over time. The summary ends with every per-tick signal of the recording (range and last value). Names,
units and shapes come from the recording's own schema (robot_side.tick_record's table, written into the file), so
a signal added to the table shows here without a change to this file. Works on recordings of either clock and
either plant, and on schema 1-3 recordings (read_recording renames their fields). Needs matplotlib (a dependency
of simppi).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from robot_side.recording import read_recording
from robot_side.tracking import DWELL_S, ORI_BAND_RAD, POS_BAND_M, final_entry, settled
from shared.errors import ConfigError, SimppiError

# converged (reached, settled): within 1 mm and 0.01 rad for at least DWELL_S up to the goal's end, as the robot's own
# summary (robot_side.tracking; docs/glossary.md)
BAND = (POS_BAND_M, ORI_BAND_RAD)
# Plots draw values beyond +-DRAW_LIMIT at +-DRAW_LIMIT: the wire accepts any finite float64, and an axis from -1e308
# to 1e308 has no finite length for matplotlib's ticks (the text summary keeps the true values)
DRAW_LIMIT = 1e150


def drawable(v: np.ndarray) -> np.ndarray:
    """``v`` as a plot can draw it: values clipped to +-DRAW_LIMIT (NaN stays NaN: not drawn)."""
    return np.clip(np.asarray(v, dtype=np.float64), -DRAW_LIMIT, DRAW_LIMIT)


def goal_segments(ticks: dict) -> list[tuple[int, int]]:
    """[start, end) tick ranges of each goal in force."""
    g = ticks["goal"]
    if len(g) == 0:
        return []
    cuts = [0] + [int(i) for i in np.flatnonzero(np.diff(g)) + 1] + [len(g)]
    return list(zip(cuts[:-1], cuts[1:], strict=True))


def summarize(run: dict) -> dict:
    """The numbers of the text summary."""
    t = run["ticks"]
    n = len(t["t_s"])
    out = {"ticks": n, "duration_s": float(t["t_s"][-1] - t["t_s"][0]) + (float(np.median(np.diff(t["t_s"])))
                                                                            if n > 1 else 0.0) if n else 0.0,
           "metadata": run["metadata"], "goals": []}
    for a, b in goal_segments(t):
        pos, ori, ts = t["pos_err"][a:b], t["ori_err"][a:b], t["t_s"][a:b]
        entered = final_entry(ts, (pos < BAND[0]) & (ori < BAND[1]))  # the band's edge is outside, as the tracker's
        converged = settled(entered, float(ts[-1]))
        out["goals"].append({"goal_id": int(t["goal"][a]), "start_s": float(ts[0]),
                             "position": [float(v) for v in t["goal_pos"][a]],
                             "converged": bool(converged),
                             "convergence_time_s": entered - float(ts[0]) if converged else None,
                             "settled_for_s": None if entered is None else float(ts[-1]) - entered,
                             "final_pos_err_m": float(pos[-1]), "final_ori_err_rad": float(ori[-1])})
    for key in ("rtt_us", "solve_us"):
        v = t[key][np.isfinite(t[key])]
        out[key] = ({"count": int(len(v)), "p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                     "max": float(v.max())} if len(v) else {"count": 0})
    ess = t["ess"][np.isfinite(t["ess"])] if "ess" in t else np.zeros(0)
    out["ess"] = ({"count": int(len(ess)), "p5": float(np.percentile(ess, 5)), "p50": float(np.percentile(ess, 50)),
                   "below_1_5": float(np.mean(ess < 1.5))} if len(ess) else {"count": 0})
    on_time = t["on_time"] > 0.5
    out["deadline_misses"] = int(n - on_time.sum())
    out["braking_ticks"] = int((t["braking"] > 0.5).sum())
    out["recording"] = (run["summary"] or {}).get("recording")
    out["schema_version"] = run.get("schema_version")
    out["signals"] = signals(run)
    return out


def signals(run: dict) -> dict:
    """Every per-tick field of the recording, as its schema describes it: unit, shape, how many ticks hold a finite
    value, the range over all its values and the last tick's value."""
    out = {}
    for name, info in run["fields"].items():
        v = run["ticks"][name]
        finite = np.isfinite(v).reshape(len(v), -1).all(axis=1) if len(v) else np.zeros(0, dtype=bool)
        vals = v[np.isfinite(v)]
        out[name] = {"unit": info["unit"], "shape": list(info["shape"]), "kind": info["kind"], "doc": info["doc"],
                     "finite_ticks": int(finite.sum()),
                     "min": float(vals.min()) if len(vals) else None, "max": float(vals.max()) if len(vals) else None,
                     "last": np.asarray(v[-1]).tolist() if len(v) else None}
    return out


def label(run: dict, name: str) -> str:
    """An axis label from the recording's schema: the field's name and unit."""
    unit = run["fields"].get(name, {}).get("unit", "")
    return f"{name} [{unit}]" if unit else name


def format_summary(s: dict) -> str:
    md = s["metadata"]
    lines = [f"recording: {s['ticks']} ticks, {s['duration_s']:.3f} s; mode {md.get('mode', '?')}, plant "
             f"{md.get('plant', '?')}"]
    if s["goals"]:
        lines.append(f"goals: reached = within {BAND[0] * 1e3:g} mm / {BAND[1]:g} rad without a break for >= "
                     f"{DWELL_S:g} s up to the goal's end, timed from the start of that stay")
    for g in s["goals"]:
        tc = (f"reached in {g['convergence_time_s']:.3f} s" if g["converged"] else "not reached"
              + (f" (in the band for the last {g['settled_for_s']:.3f} s only)" if g.get("settled_for_s") is not None
                 else ""))
        lines.append(f"goal {g['goal_id']} at {g['start_s']:.3f} s ({', '.join('%.3f' % v for v in g['position'])}): "
                     f"{tc}; final {g['final_pos_err_m'] * 1e3:.3f} mm / {g['final_ori_err_rad']:.4f} rad")
    for key, label in (("rtt_us", "robot round trip"), ("solve_us", "solver solve time")):
        r = s[key]
        lines.append(f"{label}: " + (f"p50 {r['p50']:.0f} us, p99 {r['p99']:.0f} us, max {r['max']:.0f} us "
                                      f"({r['count']} commands)" if r["count"] else "none recorded"))
    e = s.get("ess", {"count": 0})
    lines.append("effective sample size (eq. 25): " + (f"p5 {e['p5']:.2f}, p50 {e['p50']:.2f}, below 1.5 on "
                                                       f"{100 * e['below_1_5']:.1f} % of {e['count']} commands"
                                                       if e["count"] else "not recorded"))
    lines.append(f"deadline misses: {s['deadline_misses']} of {s['ticks']} ticks; braking ticks: "
                 f"{s['braking_ticks']}")
    if s["recording"]:
        r = s["recording"]
        lines.append(f"rows written {r['rows_written']}, dropped {r['rows_dropped']}" +
                     (f"; cut short ({r['cut_short']}): {s['ticks']} ticks readable of "
                      f"{r.get('rows_encoded_before_cut')} encoded" if r.get("cut_short") else ""))
    lines.append(f"per-tick signals (recording schema {s.get('schema_version')}): name [unit] shape: min .. max, "
                 "ticks with a finite value")
    for name, g in s.get("signals", {}).items():
        unit = f" [{g['unit']}]" if g["unit"] else ""
        shape = "x".join(map(str, g["shape"])) or "1"
        rng = f"{g['min']:.6g} .. {g['max']:.6g}" if g["min"] is not None else "no finite value"
        lines.append(f"  {name}{unit} {shape}: {rng}, {g['finite_ticks']} ticks")
    extreme = [n for n, g in s.get("signals", {}).items()
               if g["min"] is not None and max(abs(g["min"]), abs(g["max"])) > DRAW_LIMIT]
    if extreme:
        lines.append(f"the plots draw values beyond +-{DRAW_LIMIT:g} at +-{DRAW_LIMIT:g} ({', '.join(extreme)})")
    return "\n".join(lines)


def plot(run: dict, out: Path, extra: tuple[str, ...] = ()) -> list[Path]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise SimppiError("simppi-report needs matplotlib, a dependency of simppi: pip install -e .") from exc
    t = {name: drawable(v) for name, v in run["ticks"].items()}
    ts = t["t_s"]
    starts = [ts[a] for a, _ in goal_segments(t)][1:]
    files = []

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)

    time_label = label(run, "t_s")
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax[0].semilogy(ts, np.maximum(t["pos_err"], 1e-7))
    ax[0].set_ylabel(label(run, "pos_err"))
    ax[1].semilogy(ts, np.maximum(t["ori_err"], 1e-7))
    ax[1].set_ylabel(label(run, "ori_err"))
    ax[1].set_xlabel(time_label)
    for a, limit in zip(ax, BAND, strict=True):
        a.axhline(limit, color="gray", lw=0.8, ls="--")
        for s in starts:
            a.axvline(s, color="k", lw=0.6, alpha=0.5)
    save(fig, "errors.png")

    fig, ax = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    ax[0].plot(ts, t["dt2_s"])
    ax[0].set_ylabel(label(run, "dt2_s"))
    ax[1].plot(ts, t["horizon_s"])
    ax[1].set_ylabel(label(run, "horizon_s"))
    ax[1].set_xlabel(time_label)
    save(fig, "horizon.png")

    ess = t.get("ess")
    if ess is not None and np.isfinite(ess).any():  # schema-2 recordings: the solver's ESS of eq. 25 per tick
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
        ax[0].semilogy(ts, np.maximum(ess, 1.0))
        ax[0].set_xlabel(time_label)
        ax[0].set_ylabel(label(run, "ess"))
        v = ess[np.isfinite(ess)]
        ax[1].hist(v, bins=np.geomspace(1.0, max(2.0, float(v.max())), 40))
        ax[1].set_xscale("log")
        ax[1].set_xlabel("effective sample size (sum w)^2 / sum w^2")
        ax[1].set_ylabel("commands")
        save(fig, "ess.png")

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for a, key in ((ax[0], "rtt_us"), (ax[1], "solve_us")):
        v = t[key][np.isfinite(t[key])]
        if len(v):
            a.hist(v, bins=60)
            a.axvline(np.percentile(v, 99), color="r", lw=0.8, label="p99")
            a.legend()
        a.set_xlabel(label(run, key))
        a.set_ylabel("commands")
    save(fig, "latency.png")

    fig, ax = plt.subplots(figsize=(8, 3))
    bin_s = 0.1
    edges = np.arange(ts[0], ts[-1] + bin_s, bin_s) if len(ts) else np.array([0.0, bin_s])
    missed = t["on_time"] < 0.5
    counts, _ = np.histogram(ts[missed], bins=edges)
    ax.step(edges[:-1], counts, where="post", label="deadline misses per 100 ms")
    braking, _ = np.histogram(ts[t["braking"] > 0.5], bins=edges)
    ax.step(edges[:-1], braking, where="post", label="braking ticks per 100 ms")
    ax.set_xlabel(time_label)
    ax.legend()
    save(fig, "misses.png")

    for name in extra:  # --field: any recorded field over time, one line per component
        v = t[name].reshape(len(ts), -1)
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for j in range(v.shape[1]):
            ax.plot(ts, v[:, j], lw=0.8, label=f"{name}[{j}]" if v.shape[1] > 1 else name)
        if 1 < v.shape[1] <= 9:
            ax.legend(fontsize=7)
        ax.set_ylabel(label(run, name))
        ax.set_xlabel(time_label)
        ax.set_title(run["fields"][name]["doc"], fontsize=9)
        save(fig, f"field_{name}.png")
    return files


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="simppi-report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", metavar="RUN", help="a recording written with --record (.mcap)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: RUN without .mcap, + _report)")
    p.add_argument("--field", action="append", default=[], metavar="NAME",
                   help="also plot this per-tick field over time (field_NAME.png); repeatable")
    args = p.parse_args(argv)
    run_path = Path(args.run)
    if not run_path.is_file():
        raise ConfigError("RUN", args.run, "an existing .mcap file written with --record")
    out = Path(args.out) if args.out else run_path.with_name(run_path.stem + "_report")
    run = read_recording(run_path)
    if not len(run["ticks"].get("t_s", ())):
        raise SimppiError(f"{run_path} holds no ticks")
    for name in args.field:
        if name not in run["fields"]:
            raise ConfigError("--field", name, f"a field of this recording: {', '.join(run['fields'])}")
    out.mkdir(parents=True, exist_ok=True)
    text = format_summary(summarize(run))
    (out / "summary.txt").write_text(text + "\n")
    files = plot(run, out, tuple(args.field))
    print(text)
    print(f"wrote {out / 'summary.txt'}, " + ", ".join(str(f) for f in files))
    return 0


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()

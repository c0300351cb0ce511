"""scripts/reproduce.py: --quick runs every experiment and writes the results page, plots and data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from harness import experiments
from harness.experiments import cli, runner
from harness.experiments import goals as goals_experiment
from shared.arms import process_arms
from shared.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def test_quick_writes_every_experiment(tmp_path):
    """One --quick run: results.md has every experiment's table and plot; each plot is a PNG; the data is sane."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--quick", "--no-progress",
                           "--out", str(tmp_path)], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    page = (tmp_path / "results.md").read_text()
    assert "Not run yet" not in page
    for name, (title, _) in experiments.EXPERIMENTS.items():
        assert f"## {title}" in page and f"img/results_{name}.png" in page
        assert (tmp_path / "img" / f"results_{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        res = json.loads((tmp_path / "results_data" / f"{name}.json").read_text())
        assert res["quick"] and res["rows"] and all(len(row) == len(res["columns"]) for row in res["rows"])
    table2 = json.loads((tmp_path / "results_data" / "table2.json").read_text())
    # N x K x P (conventional) and N x P (single-instance)
    assert [row[1] for row in table2["rows"]] == [64 * 10 * 2, 64 * 2, 64 * 2, 64 * 10 * 2, 64 * 2]
    fig15 = json.loads((tmp_path / "results_data" / "fig15.json").read_text())
    assert [row[1] for row in fig15["rows"]].count("reachable") == 5 and len(fig15["rows"]) == 9
    assert "ours: PASS a command from a finite sample at every tick" in fig15["summary"]
    assert "**Stale**" not in page  # every result just measured under today's defaults
    goals = json.loads((tmp_path / "results_data" / "goals.json").read_text())
    quick = experiments.QUICK["goals"]
    m, seeds = quick.extra["goals"], quick.extra["seeds"]
    assert [(row[0], row[1]) for row in goals["rows"]] == [(arm, s) for arm in process_arms() for s in seeds]
    assert goals_experiment.goals_arms() == list(process_arms())  # every shipped arm the processes run (shared.arms)
    col = goals["columns"].index
    for row in goals["rows"]:
        assert row[col("goals M")] == m and 0 <= row[col("reached")] <= m
        run = next(r for r in goals["runs"] if (r["arm"], r["seed"]) == (row[0], row[1]))
        # the row's counts are its run's goals' (bench_goals.score per goal, summed)
        assert row[col("joint-limit violation ticks")] == sum(g["limit_ticks"] for g in run["goals"])
        assert row[col("self-contact ticks")] == sum(g["contact_ticks"] for g in run["goals"])
        samples = load_config(overrides=[f'model.robot="{row[0]}"', *quick.overrides]).mppi.samples
        assert 0 < float(row[col("ESS p5")]) <= float(row[col("ESS p50")]) <= samples  # ESS <= N
    for run in goals["runs"]:  # the per-goal results bench_goals.score gave, one per goal held the quick hold
        assert run["device"] == "cpu" and run["hold_s"] == quick.duration_s and len(run["goals"]) == m
        assert run["summary"]["reached"] == sum(g["reached"] for g in run["goals"])
    assert "FR3 against simppi's target" in goals["summary"] and "UR5 against simppi's target" in goals["summary"]
    assert goals["device"] == "cpu" and "Warp CPU solver" in goals["machine"]
    assert any("the planner on the Warp device cpu" in line for line in goals["setup"])


def test_a_result_under_other_defaults_is_marked_stale(tmp_path):
    """The page marks a section stale, naming the default values that changed, when a recorded default differs
    from today's; not when they agree (a field added since does not count); and when none was recorded."""
    (tmp_path / "results_data").mkdir()
    now = runner.defaults_snapshot()
    base = {"quick": False, "command": "c", "date": "d", "machine": "m", "wall_s": 1.0, "setup": [],
            "columns": ["a"], "rows": [[1]]}
    older = {k: v for k, v in now.items() if k != "fr3:mppi.seed"}  # as if mppi.seed were added since
    changed = dict(now, **{"fr3:horizon.dt2_max_s": "0.25"})
    for name, defaults in (("table2", older), ("fig9", changed), ("fig10", None),
                           ("fig11", dict(now, **{"planar2:horizon.dt2_max_s": "0.25"}))):  # not an arm it ran
        res = dict(base, defaults=defaults) if defaults is not None else dict(base)
        (tmp_path / "results_data" / f"{name}.json").write_text(json.dumps(res))
    page = experiments.render(tmp_path)
    sections = {title: page.split(f"## {title}")[1].split("## ")[0] for title, _ in experiments.EXPERIMENTS.values()}
    titles = {name: title for name, (title, _) in experiments.EXPERIMENTS.items()}
    assert "Stale" not in sections[titles["table2"]] and "Stale" not in sections[titles["fig11"]]
    assert "**Stale** (defaults changed since: `fr3:horizon.dt2_max_s`)" in sections[titles["fig9"]]
    assert "were not recorded" in sections[titles["fig10"]]


def test_a_default_recorded_under_its_old_key_is_compared_under_its_new_one():
    """A result recorded before [mppi]'s sub-tables ("fr3:mppi.goal_ik_restarts") is checked against today's
    "fr3:mppi.goal_ik.restarts": stale when that value differs, not when it agrees, and named by its new key."""
    now = runner.defaults_snapshot()
    assert runner.current_key("ur5:mppi.informed") == "ur5:mppi.informed.mode"
    assert runner.current_key("fr3:mppi.samples") == "fr3:mppi.samples"
    same = {"fr3:mppi.goal_ik_restarts": now["fr3:mppi.goal_ik.restarts"], "fr3:mppi.fusion": now[
        "fr3:mppi.kernels.fusion"]}
    assert runner.stale_fields(same) == []
    assert runner.stale_fields(dict(same, **{"fr3:mppi.goal_ik_restarts": "1"})) == ["fr3:mppi.goal_ik.restarts"]


def test_unknown_experiment_fails_before_running(capsys):
    """A misspelt experiment name exits with status 2 and lists the valid ones."""
    assert cli.main(["fig99", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err
    assert "fig99" in err and "table2" in err


def test_quick_without_out_leaves_docs_alone():
    """--quick without --out writes to a new temporary directory (printed), never over the full results in docs/."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    docs = ROOT / "docs"
    before = {p: p.stat().st_mtime_ns for p in docs.rglob("*") if p.is_file()}
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--quick", "--no-progress",
                           "table2"], env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("wrote ")][-1]
    out = Path(line.split(" ", 1)[1])
    assert out.exists() and docs.resolve() not in out.resolve().parents
    assert "Quick run" in out.read_text()
    assert {p: p.stat().st_mtime_ns for p in docs.rglob("*") if p.is_file()} == before
    import shutil

    shutil.rmtree(out.parent)


def _bench_summary(goals: int, reached: int, median: float | None, violations: int = 0, contacts: int = 0) -> dict:
    return {"goals": goals, "reached": reached, "fraction_reached": reached / goals,
            "time_to_band_s": {"median": median, "p90": median}, "joint_limit_violation_ticks": violations,
            "self_contact_ticks": contacts}


def test_goals_summary_judges_each_arm_against_its_issue():
    """Issue 12's FR3 target (>= 98 %, median <= 2.5 s, 0 violations, 0 self-contacts) and issue 14's UR5 target
    (>= 95 %, 0, 0): met, or missed by how much, per arm."""
    met = goals_experiment.goals_summary({"fr3": _bench_summary(150, 147, 2.45), "ur5": _bench_summary(150, 143, 4.0)},
                                         5.0)
    assert "FR3 against simppi's target: met;" in met and "UR5 against simppi's target: met;" in met
    assert "MISSED" not in met and "held" not in met
    missed = goals_experiment.goals_summary({"fr3": _bench_summary(150, 146, 2.6),
                                      "ur5": _bench_summary(150, 142, None, violations=3, contacts=1)}, 1.0)
    fr3, ur5 = missed.split("UR5")
    assert "missed (2 of 4 checks)" in fr3 and "1 more goals needed" in fr3 and "0.1 s over" in fr3
    assert "missed (3 of 3 checks)" in ur5 and "1 more goals needed" in ur5
    assert "MISSED: 3 joint-limit violation ticks" in ur5 and "MISSED: 1 self-contact ticks" in ur5
    assert "these were held 1 s" in missed


def test_parallel_workers_fresh_in_order_and_a_failure_fails_all():
    """Runner.parallel: each call in its own fresh process, results in the order of the calls (not of their
    ending); a worker's exception, or a worker that dies without an answer, raises naming the call and stops the
    workers still running."""
    import multiprocessing
    import signal

    import pytest

    r = experiments.Runner(False, jobs=2)
    assert r.parallel(eval, [("slow", ("__import__('time').sleep(1.0) or 'first'",)), ("fast", ("'second'",))]) \
        == ["first", "second"]
    pids = experiments.Runner(False, jobs=1).parallel(eval,
                                                      [(str(i), ("__import__('os').getpid()",)) for i in range(3)])
    assert len(set(pids)) == 3 and os.getpid() not in pids
    with pytest.raises(RuntimeError, match=r"worker 'bad' failed: ZeroDivisionError") as exc:
        r.parallel(eval, [("sleeper", ("__import__('time').sleep(60)",)), ("bad", ("1 / 0",))])
    assert f"stopped the workers still running: 'sleeper' (exit code -{int(signal.SIGTERM)})" in str(exc.value)
    assert multiprocessing.active_children() == []
    with pytest.raises(RuntimeError, match=r"worker 'dies' died without an answer \(exit code 3\)"):
        r.parallel(eval, [("dies", ("__import__('os')._exit(3)",))])


def test_jobs_and_device_are_validated(capsys):
    """--jobs takes a whole number >= 1 and --device cpu or cuda; anything else exits with status 2 naming the
    flag, before running anything."""
    import pytest

    for argv, flag in ((["--jobs", "0"], "--jobs"), (["--jobs", "two"], "--jobs"), (["--jobs", "-1"], "--jobs"),
                       (["--device", "gpu"], "--device"), (["--device", "cuda:0"], "--device")):
        with pytest.raises(SystemExit) as exc:
            cli.main([*argv, "table2", "--out", "/nonexistent"])
        assert exc.value.code == 2
        assert f"argument {flag}" in capsys.readouterr().err


def test_device_cuda_without_a_gpu_exits_2(capsys):
    """--device cuda on a host with no CUDA device: status 2 naming the flag, nothing run."""
    import pytest
    import warp as wp

    wp.init()
    if wp.get_cuda_device_count() > 0:
        pytest.skip("a CUDA device is present here")
    assert cli.main(["--device", "cuda", "table2", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err
    assert "argument --device" in err and "no CUDA device" in err


def test_seeds_flag_picks_the_goal_seeds_and_is_refused_elsewhere(tmp_path, capsys):
    """--seeds replaces the goals experiment's seeds (recorded in its command and rows); without goals named, or
    with a seed twice or negative, it is refused before anything runs."""
    assert cli.main(["--quick", "--out", str(tmp_path), "fig11", "--seeds", "1"]) == 2
    assert "only the goals experiment has seeds" in capsys.readouterr().err
    assert cli.main(["--quick", "--out", str(tmp_path), "goals", "--seeds", "1", "1"]) == 2
    assert "each seed once" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--quick", "--out", str(tmp_path), "goals", "--seeds", "-1"])
    assert "expected a whole number >= 0" in capsys.readouterr().err
    assert not (tmp_path / "results_data").exists()  # nothing ran
    assert cli.main(["--quick", "--no-progress", "--jobs", "1", "--out", str(tmp_path), "goals",
                           "--seeds", "3"]) == 0
    goals = json.loads((tmp_path / "results_data" / "goals.json").read_text())
    assert [(row[0], row[1]) for row in goals["rows"]] == [("fr3", 3), ("ur5", 3)]
    assert goals["command"].endswith("goals --seeds 3") and [run["seed"] for run in goals["runs"]] == [3, 3]


def test_merge_goals_joins_seed_runs_and_refuses_mismatches(tmp_path, capsys):
    """--merge-goals: two `goals --seeds` runs become one result with every (arm, seed) row, the pooled rows
    recomputed from the per-goal results (no ESS there), and a page; a part twice, a missing part or a part of
    another size is refused and writes nothing."""
    a, b, out = tmp_path / "a", tmp_path / "b", tmp_path / "out"
    for d, seed in ((a, "0"), (b, "1")):
        assert cli.main(["--quick", "--no-progress", "--jobs", "1", "--out", str(d), "goals",
                               "--seeds", seed]) == 0
    assert cli.main(["--out", str(out), "--merge-goals", str(a), str(a)]) == 2
    assert "fr3 seed 0 is in more than one part" in capsys.readouterr().err
    assert cli.main(["--out", str(out), "--merge-goals", str(a), str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err
    full = json.loads((b / "results_data" / "goals.json").read_text())
    c = tmp_path / "c"
    (c / "results_data").mkdir(parents=True)
    (c / "results_data" / "goals.json").write_text(json.dumps({**full, "quick": False}))
    assert cli.main(["--out", str(out), "--merge-goals", str(a), str(c)]) == 2
    assert "differ in their size" in capsys.readouterr().err
    quick = full["overrides"]  # the --quick sizes' overrides, recorded as a field
    def goals_line(res):
        return next(i for i, text in enumerate(res["setup"]) if "each arm's defaults" in text)

    assert quick and full["setup"][goals_line(full)].endswith(f"each arm's defaults and {quick}.")
    (c / "results_data" / "goals.json").write_text(json.dumps({**full, "overrides": ["mppi.samples=64"]}))
    assert cli.main(["--out", str(out), "--merge-goals", str(a), str(c)]) == 2
    assert f"ran with different overrides: ['mppi.samples=64'] against {quick}" in capsys.readouterr().err
    # a part written before the field: its overrides are read from its goals line
    legacy = {k: v for k, v in full.items() if k != "overrides"}
    i = goals_line(legacy)
    legacy["setup"] = [*legacy["setup"][:i], legacy["setup"][i].replace(f"and {quick}.", f"and {[*quick, 'x=1.']}."),
                       *legacy["setup"][i + 1:]]
    (c / "results_data" / "goals.json").write_text(json.dumps(legacy))
    assert cli.main(["--out", str(out), "--merge-goals", str(a), str(c)]) == 2
    assert f"ran with different overrides: {[*quick, 'x=1.']} against {quick}" in capsys.readouterr().err
    assert not (out / "results_data").exists()
    assert cli.main(["--out", str(out), "--merge-goals", str(a), str(b)]) == 0
    merged = json.loads((out / "results_data" / "goals.json").read_text())
    parts = [json.loads((d / "results_data" / "goals.json").read_text()) for d in (a, b)]
    assert [(row[0], row[1]) for row in merged["rows"]] == [("fr3", 0), ("fr3", 1), ("fr3", "all"),
                                                          ("ur5", 0), ("ur5", 1), ("ur5", "all")]
    by_seed = {(row[0], row[1]): row for part in parts for row in part["rows"]}
    for row in merged["rows"]:
        if row[1] != "all":
            assert row == by_seed[(row[0], row[1])]  # each seed's row as its own run gave it
    col = merged["columns"].index
    for arm in process_arms():
        pooled = next(row for row in merged["rows"] if row[:2] == [arm, "all"])
        assert pooled[col("reached")] == sum(by_seed[(arm, s)][col("reached")] for s in (0, 1))
        assert pooled[col("goals M")] == 2 * by_seed[(arm, 0)][col("goals M")]
        assert pooled[col("ESS p5")] == "-" and "ess" not in merged["pooled"][arm]
    assert merged["command"] == " + ".join(part["command"] for part in parts)
    assert merged["overrides"] == quick and merged["setup"][goals_line(merged)] == parts[0]["setup"][
        goals_line(parts[0])].replace("seeds 0:", "seeds 0, 1:")
    assert any(line.startswith("Merged (`reproduce.py --merge-goals`)") for line in merged["setup"])
    page = (out / "results.md").read_text()
    assert "goals --seeds 0 + python scripts/reproduce.py --quick goals --seeds 1" in page
    assert (out / "img" / "results_goals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig10_summary_finds_the_partner_row_by_its_run_not_its_label():
    """The Fig. 10 verdicts are judged on the defaults' rows; a missed one is set against the row of the same
    duration and discount with eq. 29 off, found by its run (Fig10Case), whatever the labels say; rows without the
    goal's velocity are not judged."""
    from harness.experiments.fig10 import Fig10Case, fig10_summary

    def row(label, pos, ori, speed):
        return [label, repr(pos), "-", repr(ori), "-", "-", "-", "-", "-", repr(pos / 2), repr(speed), "0.1"]

    rows = [row("first", 0.004, 0.0001, 0.5), row("second", 0.0009, 0.0001, 0.05), row("third", 0.0002, 0.0001, 0.7),
            row("fourth", 0.1, 0.1, 0.9)]
    cases = [Fig10Case(0.99, 3.0, True, True), Fig10Case(0.85, 3.0, True, False), Fig10Case(0.99, 3.0, True, False),
             Fig10Case(0.99, 3.0, False, False)]
    text = fig10_summary(rows, cases)
    assert "on the defaults: first: missed (4 mm against 0.5" in text
    assert "null-space joint speed 0.5 rad/s against 0.7 with eq. 29 off (0.2 mm there)" in text  # the 0.99 row
    assert "For comparison, with eq. 29 off: second: missed" in text and "third: met" in text
    assert "fourth" not in text

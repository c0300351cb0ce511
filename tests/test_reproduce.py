"""scripts/reproduce.py: --quick runs every experiment and writes the results page, plots and data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import reproduce  # noqa: E402


def test_quick_writes_every_experiment(tmp_path):
    """One --quick run: results.md has every experiment's table and plot; each plot is a PNG; the data is sane."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--quick", "--no-progress",
                           "--out", str(tmp_path)], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    page = (tmp_path / "results.md").read_text()
    assert "Not run yet" not in page
    for name, (title, _) in reproduce.EXPERIMENTS.items():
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


def test_a_result_under_other_defaults_is_marked_stale(tmp_path):
    """The page marks a section stale, naming the default values that changed, when a recorded default differs
    from today's; not when they agree (a field added since does not count); and when none was recorded."""
    (tmp_path / "results_data").mkdir()
    now = reproduce.defaults_snapshot()
    base = {"quick": False, "command": "c", "date": "d", "machine": "m", "wall_s": 1.0, "setup": [],
            "columns": ["a"], "rows": [[1]]}
    older = {k: v for k, v in now.items() if k != "fr3:mppi.seed"}  # as if mppi.seed were added since
    changed = dict(now, **{"fr3:horizon.dt2_max_s": "0.25"})
    for name, defaults in (("table2", older), ("fig9", changed), ("fig10", None)):
        res = dict(base, defaults=defaults) if defaults is not None else dict(base)
        (tmp_path / "results_data" / f"{name}.json").write_text(json.dumps(res))
    page = reproduce.render(tmp_path)
    sections = {title: page.split(f"## {title}")[1].split("## ")[0] for title, _ in reproduce.EXPERIMENTS.values()}
    titles = {name: title for name, (title, _) in reproduce.EXPERIMENTS.items()}
    assert "Stale" not in sections[titles["table2"]]
    assert "**Stale** (defaults changed since: `fr3:horizon.dt2_max_s`)" in sections[titles["fig9"]]
    assert "were not recorded" in sections[titles["fig10"]]


def test_unknown_experiment_fails_before_running(capsys):
    """A misspelt experiment name exits with status 2 and lists the valid ones."""
    assert reproduce.main(["fig99", "--out", "/nonexistent"]) == 2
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

"""scripts/bench_solver.py runs every method, the stage breakdown and the sweep, and writes its JSON (tiny counts;
no timing is asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_solver_writes_every_section(tmp_path):
    """Both precisions in one run (--precision float32 float64): every method, stage table and sweep point in each."""
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(ROOT / "scripts" / "bench_solver.py"), "--device", "cpu", "--solves", "3",
           "--warmup", "1", "--stage-solves", "1", "--sweep-samples", "16", "32", "--sweep-steps", "8",
           "--sweep-solves", "2", "--precision", "float32", "float64", "--fusion-ab", "off", "auto", "--json", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(out.read_text())
    assert data["precisions"] == ["float32", "float64"]
    assert sorted((r["method"], r["precision"]) for r in data["methods"]) == sorted(
        (m, p) for m in ("ours", "conventional", "spline", "storm_like") for p in ("float32", "float64"))
    for precision in ("float32", "float64"):
        check_precision(data, precision)
    assert [(r["samples"], r["steps"], r["precision"]) for r in data["sweep"]] == [
        (16, 8, "float32"), (16, 8, "float64"), (32, 8, "float32"), (32, 8, "float64")]
    assert "stage breakdown" in proc.stdout and "x ours p50" in proc.stdout and "float32 p50" in proc.stdout
    assert {k: v["solves"] for k, v in data["interleaved"].items()} == {"float32": 3, "float64": 3}
    assert {p: sorted(v) for p, v in data["fusion_ab"].items()} == {p: ["auto", "off"] for p in ("float32", "float64")}
    assert data["machine"]["versions"]["warp-lang"]


def check_precision(data, precision):
    methods = {r["method"]: r for r in data["methods"] if r["precision"] == precision}
    assert set(methods) == {"ours", "conventional", "spline", "storm_like"}
    for name, r in methods.items():  # each method's p50 over ours', as printed (two decimals)
        assert r["ratio_p50"] == round(r["p50_us"] / methods["ours"]["p50_us"], 2), name
    assert (methods["ours"]["sampled"], methods["conventional"]["sampled"], methods["spline"]["sampled"]) == \
        (7, 64 * 7, 2 * 7)
    assert (methods["storm_like"]["samples"], methods["storm_like"]["steps"]) == (500, 30)
    for name, r in methods.items():
        assert r["solves"] == 3 and 0 < r["p50_us"] <= r["p99_us"] <= r["max_us"] * 1.001 + 1, name
        grouped = data["stages"][precision][name]["grouped"]
        # mppi.kernels.fusion "auto" on the CPU: horizon + sampling in one kernel, the state staged where the kernels
        # read it and the result written by the update kernel (no copies)
        assert r["fusion"] == "auto" and r["stages"][0] == "horizon + sampling", name
        assert {"horizon + sampling (eq. 26-27, one kernel)", "cost", "update (eq. 25)"} <= set(grouped), name
        assert not {"copies", "horizon (eq. 26-27)", "sampling"} & set(grouped), name
        assert ("state update" in grouped) == (name != "ours")
    assert "state update (eq. 16 alone)" in data["stages"][precision]["ours"]["grouped"]
    assert "8" in data["crossing_1ms"][precision]


def test_precision_report_prints_both_precisions():
    """scripts/precision_report.py compares each precision with the reference (tiny counts): float64 to ~1e-15."""
    cmd = [sys.executable, str(ROOT / "scripts" / "precision_report.py"), "--solves", "1", "--configurations", "50"]
    proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = {line.split(":")[0] + ("m" if "manipulability" in line else ""): line for line in proc.stdout.splitlines()
             if line.startswith("float")}
    assert set(lines) == {"float32", "float64", "float32m", "float64m"}
    u_star64 = float(lines["float64"].rsplit("max ", 1)[1])
    assert u_star64 < 1e-8

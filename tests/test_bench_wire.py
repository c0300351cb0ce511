"""scripts/bench_wire.py runs briefly and prints and writes every row (no timing is asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CODEC_ROWS = ("encode state", "encode state, 16 obstacles", "decode state", "decode state, 16 obstacles",
              "encode command", "decode command")
SERVER_ROWS = (*(f"{kind}, {transport}{auth}" for transport in ("tcp", "ipc") for auth in ("", ", curve")
                  for kind in ("server overhead", "round trip - solve")),
               "server overhead, unix", "round trip - solve, unix")


def test_bench_wire_prints_and_writes_every_row(tmp_path):
    """Every codec row has both ways (slow, fast), every server row (tcp and ipc, plain and CURVE, and unix, a
    StubPlanner in a child process) its samples; each a p50 <= p99 <= max, and the table on stdout names every row."""
    out = tmp_path / "wire.json"
    cmd = [sys.executable, str(ROOT / "scripts" / "bench_wire.py"), "--repeat", "200", "--states", "50",
           "--json", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    table = json.loads(out.read_text())
    assert list(table) == [*CODEC_ROWS, *SERVER_ROWS]
    for row, ways in table.items():
        assert sorted(ways) == (["fast", "slow"] if row in CODEC_ROWS else ["fast"]), row
        for s in ways.values():
            assert s["n"] == (200 if row in CODEC_ROWS else 50) and s["p50"] <= s["p99"] <= s["max"], row
        assert row in proc.stdout
    assert table["server overhead, tcp"]["fast"]["p50"] > 0  # a time was measured (t_send_ns after t_recv_ns)


def test_bench_wire_refuses_bad_counts():
    """A count below 1 is a clear error (exit 2), nothing run."""
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_wire.py"), "--states", "0"], cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--states" in proc.stderr


def test_stub_planner_has_the_planners_interface():
    """StubPlanner has the Planner's methods the server calls and answers with a PlanResult at once."""
    import numpy as np

    from solver_side.planner import Planner, PlanResult
    from solver_side.stub_planner import StubPlanner

    for name in ("set_world", "solve", "reset", "term_breakdown"):
        assert callable(getattr(Planner, name)) and callable(getattr(StubPlanner, name)), name
    stub = StubPlanner(ddq=[1.0] * 7)
    stub.set_world(np.zeros((2, 15)), 3)
    result = stub.solve(None, None, None, None)
    assert isinstance(result, PlanResult) and result.ddq.tolist() == [1.0] * 7 and stub.world.count == 2

"""scripts/fuzz_protocol.py at a CI-sized count: both decoders and both sockets, no crash, every reject counted."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.test_e2e import ROOT, env


def test_fuzz_both_decoders_and_both_sockets(tmp_path):
    """2000 fuzz messages per target: the script passes, and every target accounts for every message."""
    out = tmp_path / "fuzz.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "fuzz_protocol.py"), "--count", "2000", "--seed",
                           "1", "--json", str(out)], env=env(), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    for name in ("decode_state", "decode_command"):
        assert r[name]["ok"] and r[name]["accepted"] + r[name]["rejected"] == 2000 and r[name]["rejected"] > 1000
        assert sum(r[name]["by_reason"].values()) == r[name]["rejected"] and not r[name]["broken_accepts"]
    s = r["solver_socket"]
    assert s["ok"] and s["crash"] is None and s["rejected"] > 1000
    assert s["rejected"] + s["solved"] + s["stale_dropped"] + s["old_run_dropped"] + s["duplicate_dropped"] + \
        s["out_of_order_dropped"] + s["flood_dropped"] == 2000
    b = r["robot_socket"]
    assert b["ok"] and b["crash"] is None and b["received"] + b["rejected"] == 2000

"""robot_side.host: the real-robot host settings are applied as configured, or refused with the field named."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from shared.config import load_config
from shared.errors import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_as_nobody(overrides: list[str]) -> subprocess.CompletedProcess:
    """apply_host_settings in a child process that drops root (to nobody) once everything is imported: an ordinary
    user's rights, without rtprio or memlock grants (limits 0 and 64 KiB, the ordinary scheduler: a parent that is
    itself real-time, e.g. after libfranka raised a thread's priority, would otherwise pass both on)."""
    code = ("import os, sys, ctypes, ctypes.util, resource; from robot_side.host import apply_host_settings; "
            "from shared.config import load_config; from shared.errors import ConfigError\n"
            "rc = load_config(overrides=sys.argv[1:]).robot\n"
            "os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
            "resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))\n"
            "resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))\n"
            "os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
            "try:\n print(apply_host_settings(rc))\n"
            "except ConfigError as e:\n print('REFUSED', e); sys.exit(2)")
    return subprocess.run([sys.executable, "-c", code, *overrides], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


def test_defaults_change_nothing():
    """Off by default: no affinity, no SCHED_FIFO, no memory lock."""
    from robot_side.host import apply_host_settings

    assert apply_host_settings(load_config().robot) == {}


def test_affinity_is_applied_in_a_child_and_a_core_that_is_not_there_is_refused():
    """robot.cpu_affinity pins the process (checked in a child process); a core it may not use fails before
    anything moves, naming the field and the cores it may use."""
    code = ("from robot_side.host import apply_host_settings; from shared.config import load_config; import os; "
            "apply_host_settings(load_config(overrides=['robot.cpu_affinity=[0]']).robot); "
            "print(sorted(os.sched_getaffinity(0)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "[0]", out.stderr
    from robot_side.host import apply_host_settings

    with pytest.raises(ConfigError, match="robot.cpu_affinity"):
        apply_host_settings(load_config(overrides=["robot.cpu_affinity=[4095]"]).robot)


@pytest.mark.parametrize("text, field", [("robot.cpu_affinity='all'", "robot.cpu_affinity"),
                                         ("robot.cpu_affinity=[-1]", "robot.cpu_affinity"),
                                         ("robot.realtime_priority=100", "robot.realtime_priority"),
                                         ("robot.lock_memory=1", "robot.lock_memory")])
def test_bad_values_fail_in_the_config(text, field):
    """Out-of-range or mistyped settings are refused when the configuration is read."""
    with pytest.raises(ConfigError, match=field):
        load_config(overrides=[text])


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop to an ordinary user")
@pytest.mark.parametrize("text, field", [("robot.realtime_priority=80", "robot.realtime_priority"),
                                         ("robot.lock_memory=true", "robot.lock_memory")])
def test_an_ordinary_user_is_refused_with_the_field_named(text, field):
    """Without the rights (an ordinary user, no rtprio / memlock grant) SCHED_FIFO and mlockall are refused:
    ConfigError naming the field and what would grant it, never a run with less than was asked."""
    out = run_as_nobody([text])
    assert out.returncode == 2 and out.stdout.startswith("REFUSED") and field in out.stdout, out.stdout + out.stderr

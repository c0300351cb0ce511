"""Real-time settings of the robot process's host (docs/realtime.md): CPU affinity, SCHED_FIFO, mlockall.

All three are off by default (a shared development machine needs none); on a robot's host they keep the 1 kHz tick
on its own core, ahead of ordinary processes, and its memory out of swap:

* ``robot.cpu_affinity``: the cores the robot process may run on (``os.sched_setaffinity``);
* ``robot.realtime_priority``: 1-99 puts the process under SCHED_FIFO at that priority (``os.sched_setscheduler``;
  needs root, CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf, as libfranka's own setup does);
* ``robot.lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (needs CAP_IPC_LOCK or a memlock limit).

:func:`apply_host_settings` runs before anything moves; a setting the host refuses raises ConfigError naming the
field, what failed and what would grant it, so a run never starts with less than it was told to have.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

from shared.config import RobotConfig
from shared.errors import ConfigError

_MCL_CURRENT, _MCL_FUTURE = 1, 2


def apply_host_settings(rc: RobotConfig) -> dict:
    """Apply the configured affinity, SCHED_FIFO priority and memory lock to this process; returns what was set."""
    done: dict = {}
    if rc.cpu_affinity:
        cores = set(rc.cpu_affinity)
        try:
            os.sched_setaffinity(0, cores)
        except (OSError, ValueError) as exc:
            raise ConfigError("robot.cpu_affinity", list(rc.cpu_affinity),
                              f"cores this process may use ({sorted(os.sched_getaffinity(0))}): {exc}") from None
        done["cpu_affinity"] = sorted(cores)
    if rc.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rc.realtime_priority))
        except (OSError, AttributeError) as exc:
            raise ConfigError("robot.realtime_priority", rc.realtime_priority,
                              "0 (off), or run as root / with CAP_SYS_NICE / an rtprio limit for this user "
                              f"(SCHED_FIFO refused: {exc})") from None
        done["realtime_priority"] = rc.realtime_priority
    if rc.lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            raise ConfigError("robot.lock_memory", True, "false, or run as root / with CAP_IPC_LOCK / a memlock limit "
                              f"(mlockall refused: {os.strerror(err)})")
        done["lock_memory"] = True
    return done

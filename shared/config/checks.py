"""The validation helpers every section uses: each raises ConfigError(dotted field, value, what is valid).

Also the choice lists several sections share (AUTO_OFF_ON, AUTH_MODES) and the endpoint and CURVE-key checks of
[server] and [robot].
"""

from __future__ import annotations

import math
from typing import Any, Iterable

from shared.arms.arm_file import MAX_JOINTS  # the kernels' limit (solver_side.kernels.self_collision.MAX_DOF)
from shared.errors import ConfigError

NJ = 7  # joints of the FR3
# Every per-joint vector (mppi.sigma, mppi.sigma_long, mppi.control_cost, robot.start_q, plant.damping as a list)
# must have one entry per joint of the chosen robot (shared.arms.arms[model.robot].dof).
AUTO_OFF_ON = ("auto", "off", "on")
# server.auth, robot.auth, robot.goal_auth: "curve" (the default: ZeroMQ CURVE with the key store's keys, made on
# first use, or the curve_* key files when set; shared.keystore) or "none" (plain ZeroMQ, asked for by name, warned)
AUTH_MODES = ("curve", "none")


def _check_number(section: str, name: str, value: Any, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False, integer: bool = False) -> None:
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        raise ConfigError(f"{section}.{name}", value, _range_text(kind, lo, hi, lo_open))
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ConfigError(f"{section}.{name}", value, _range_text(kind, lo, hi, lo_open))
    if hi is not None and value > hi:
        raise ConfigError(f"{section}.{name}", value, _range_text(kind, lo, hi, lo_open))


def _range_text(kind: str, lo: float | None, hi: float | None, lo_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"{kind} in {'(' if lo_open else '['}{lo}, {hi}]"
    if lo is not None:
        return f"{kind} {'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{kind} <= {hi}"
    return f"a finite {kind}"


def check_vector(field: str, value: Any, n: int | None = NJ, lo: float | None = None,
                 lo_open: bool = False) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats (each above ``lo`` if given), else ConfigError for ``field``.
    ``n = None`` takes 1 to MAX_JOINTS entries (a per-joint vector whose length Config checks against the robot)."""
    count = f"{n}" if n is not None else f"1 to {MAX_JOINTS}"
    valid = f"a list of {count} finite numbers" + (f" {'>' if lo_open else '>='} {lo}" if lo is not None else "")
    if not isinstance(value, (list, tuple)) or (
            len(value) != n if n is not None else not 1 <= len(value) <= MAX_JOINTS):
        raise ConfigError(field, value, valid)
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(field, value, valid)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise ConfigError(field, value, valid)
    return tuple(float(v) for v in value)


def _check_vector(section: str, name: str, value: Any, n: int | None = NJ, lo: float | None = None,
                  lo_open: bool = False) -> tuple[float, ...]:
    return check_vector(f"{section}.{name}", value, n, lo, lo_open)


def _check_choice(section: str, name: str, value: Any, choices: Iterable[str]) -> None:
    choices = tuple(choices)
    if value not in choices:
        raise ConfigError(f"{section}.{name}", value, f"one of {choices}")


def _check_bool(section: str, name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{section}.{name}", value, "true or false")



def _check_key_pair(section: str, name_a: str, a: Any, name_b: str, b: Any) -> None:
    """Two CURVE settings that must both be set (paths) or both be empty."""
    for name, value in ((name_a, a), (name_b, b)):
        if not isinstance(value, str):
            raise ConfigError(f"{section}.{name}", value, "a path, or \"\" for the key store")
    if bool(a) != bool(b):
        empty, given = (name_a, name_b) if not a else (name_b, name_a)
        raise ConfigError(f"{section}.{empty}", "", f"a path as well, since {section}.{given} is set (CURVE needs "
                                                    "both), or both \"\"")


def _check_auth(section: str, name: str, auth: Any, keys_dir: Any, key_file: tuple[str, str]) -> None:
    """An auth mode of AUTH_MODES, the key store a path (or "" for the default one), and no key file with "none"."""
    _check_choice(section, name, auth, AUTH_MODES)
    if not isinstance(keys_dir, str):
        raise ConfigError(f"{section}.keys_dir", keys_dir, "the key store's directory, or \"\" for $SIMPPI_KEYS, "
                          "else ~/.config/simppi/keys")
    if auth == "none" and key_file[1]:
        raise ConfigError(f"{section}.{name}", auth, f"\"curve\" (the default) while {section}.{key_file[0]} is set, "
                          "or clear the key files for plain ZeroMQ")


IPC_PATH_MAX = 107  # bytes of an ipc:// path: Linux's sizeof(sockaddr_un.sun_path) - 1 (ZeroMQ's IPC_PATH_MAX_LEN)


def _check_endpoint(section: str, endpoint: Any, wildcard_port: bool = False, name: str = "endpoint") -> None:
    valid = ("a ZeroMQ endpoint such as 'tcp://127.0.0.1:5555', 'tcp://*:5555' or 'ipc:///tmp/simppi', or "
             "'unix:///tmp/simppi.sock' (one host, Unix sockets)")
    if wildcard_port:
        valid += " (the solver may bind port '*': any free port)"
    if not isinstance(endpoint, str) or "://" not in endpoint:
        raise ConfigError(f"{section}.{name}", endpoint, valid)
    transport, _, address = endpoint.partition("://")
    if transport not in ("tcp", "ipc", "inproc", "unix") or not address:
        raise ConfigError(f"{section}.{name}", endpoint, valid)
    if transport == "unix":  # shared.unix_link: an absolute socket path (the live-goal endpoint stays ZeroMQ)
        if name != "endpoint" or not address.startswith("/") or len(address.encode()) > IPC_PATH_MAX:
            raise ConfigError(f"{section}.{name}", endpoint, f"an absolute unix:// path of at most {IPC_PATH_MAX} "
                              "bytes such as 'unix:///tmp/simppi.sock'" if name == "endpoint" else
                              "a ZeroMQ endpoint (tcp:// or ipc://): unix:// is for the solver link only")
    if transport == "ipc":  # a Unix socket path: at most IPC_PATH_MAX bytes; '*' (a fresh one) only to bind
        if len(address.encode()) > IPC_PATH_MAX or (address == "*" and not wildcard_port):
            raise ConfigError(f"{section}.{name}", endpoint, f"an ipc:// path of at most {IPC_PATH_MAX} bytes such "
                              f"as 'ipc:///tmp/simppi.ipc'" + (" or 'ipc://*'" if wildcard_port else ""))
    if transport == "tcp":
        host, sep, port = address.rpartition(":")
        if wildcard_port and port == "*":
            return
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"{section}.{name}", endpoint, valid)


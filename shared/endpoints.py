"""Binding a ZeroMQ endpoint with a clear error, and an ipc:// path in use refused as a TCP port in use is.

ZeroMQ's bind of an ipc:// path replaces the file that is there: a second solver started on a running one's path
would silently take its robots (and the running one would never hear from them again). :func:`bind` refuses a path
on which a process listens, as TCP refuses a port in use; a file on which nobody listens is a stale one (its
process ended without removing it) and is replaced. ipc:// is for one host: the robot and the solver on the same
machine, a Unix socket file (any local user who may open the file may connect, unless CURVE is on).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import zmq

from shared.errors import ConfigError


def ipc_in_use(endpoint: str) -> bool:
    """True if ``endpoint`` is an ipc:// path on which a process listens now. Read from /proc/net/unix where there
    is one (a probe connection would count as a refused handshake at the listener's monitor); else a probe."""
    transport, _, path = endpoint.partition("://")
    if transport != "ipc" or path == "*" or not os.path.exists(path):
        return False
    listening = _listening_unix_paths()
    if listening is not None:
        return path in listening or os.path.abspath(path) in listening
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
        return True
    except OSError:  # refused (nobody listens: a stale file), or not a socket at all (bind says so)
        return False
    finally:
        probe.close()


_SO_ACCEPTCON = 0x10000  # /proc/net/unix's flag of a listening socket


def _listening_unix_paths() -> set[str] | None:
    """The paths of this host's listening Unix sockets (Linux: /proc/net/unix), or None where it is not there."""
    try:
        lines = Path("/proc/net/unix").read_text().splitlines()[1:]
    except OSError:
        return None
    out = set()
    for line in lines:  # Num RefCount Protocol Flags Type St Inode Path
        parts = line.split(None, 7)
        if len(parts) == 8 and int(parts[3], 16) & _SO_ACCEPTCON:
            out.add(parts[7])
    return out


def bind(sock: zmq.Socket, endpoint: str, field: str) -> None:
    """Bind ``sock`` to ``endpoint``; a ConfigError naming ``field`` if that cannot be done (a port or an ipc path
    in use, an ipc path whose folder does not exist, an address not of this host)."""
    if ipc_in_use(endpoint):
        raise ConfigError(field, endpoint, "an ipc path no running process listens on (another process serves "
                          "this one: stop it, or give another path)")
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        raise ConfigError(field, endpoint, f"an endpoint this host can bind ({exc.strerror})") from None

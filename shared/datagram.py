"""The solver link over Unix datagram sockets (``unix:///path``): one host, no ZeroMQ in between.

ZeroMQ hands every message to its I/O thread and from there to the kernel, and the receiver's I/O thread hands it
on again: four thread wake-ups a round trip before the other process is woken at all. A Unix datagram goes from
one process's ``sendto`` to the other's ``recv`` through the kernel alone (docs/realtime.md, "One host: unix://":
the ping-pong of both measured side by side). The messages are the same bytes as over ZeroMQ (shared.protocol),
one datagram each, so everything the two sides check stays as it is.

Who may talk (docs/auth.md). The solver binds a socket file at the path and makes it 0600, so the kernel lets only
processes of its own user (and root) send to it; every datagram also carries the sender's credentials, written by
the kernel (SO_PASSCRED), and one from another user is dropped and counted even if the file's mode was widened. The
robot connects its socket to that path, so the kernel delivers to it only what the solver's socket sends. No key
is involved: a process on another host cannot reach a Unix socket at all. ``auth = "none"`` (asked for by name)
leaves the file open to every local user (0666) and the credentials unchecked, with a warning.

Both classes keep the calls and the errors of the ZeroMQ sockets they stand in for (``zmq.Again`` when nothing is
queued or the peer's queue is full, ``zmq.ZMQError`` when the peer is gone), so the server and the robot's link
read both alike.
"""

from __future__ import annotations

import errno
import os
import socket
import stat
import struct

import zmq

from shared.errors import ConfigError

SCHEME = "unix"
PATH_MAX = 107  # bytes: Linux's sizeof(sockaddr_un.sun_path) - 1
_CREDS = struct.Struct("iII")  # struct ucred: pid, uid, gid
_ANC_BYTES = socket.CMSG_SPACE(_CREDS.size)
_NOWAIT = socket.MSG_DONTWAIT
_PEER_GONE = (errno.ECONNREFUSED, errno.ENOENT, errno.ENOTCONN, errno.EDESTADDRREQ)


def is_unix(endpoint: str) -> bool:
    return endpoint.startswith(SCHEME + "://")


def unix_path(endpoint: str) -> str:
    return endpoint.partition("://")[2]


def _in_use(path: str) -> bool:
    """True if a socket at ``path`` is bound by a live process (a datagram to it is not refused)."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        probe.connect(path)
        return True
    except OSError:  # refused (nobody has it bound: a stale file), or not a socket
        return False
    finally:
        probe.close()


class DatagramServerSocket:
    """The solver's end: bound at the endpoint's path, one datagram per message; a message's "identity" is its
    sender's address (the robot's autobound abstract name), as a ROUTER's would be its peer's identity.

    ``max_bytes``: the longest message accepted whole (a state's cap: server.max_message_bytes plus its world's);
    a longer datagram is received cut at ``max_bytes + 1`` bytes, so the decoder rejects it as too large. ``open_to_all``: auth = "none" (mode 0666, credentials unchecked)."""

    def __init__(self, endpoint: str, field: str, max_bytes: int, open_to_all: bool = False) -> None:
        path = unix_path(endpoint)
        if not path.startswith("/") or len(path.encode()) > PATH_MAX:
            raise ConfigError(field, endpoint, f"a unix:// socket path, absolute and of at most {PATH_MAX} bytes, "
                              "such as 'unix:///tmp/simppi.sock'")
        folder = os.path.dirname(path) or "/"
        if not os.path.isdir(folder):
            raise ConfigError(field, endpoint, f"a unix:// path in a folder that exists ({folder} does not)")
        if os.path.lexists(path):
            if not stat.S_ISSOCK(os.lstat(path).st_mode):
                raise ConfigError(field, endpoint, "a unix:// path that is free or a socket file (this one is "
                                  "another kind of file)")
            if _in_use(path):
                raise ConfigError(field, endpoint, "a unix:// path no running process has bound (another process "
                                  "serves this one: stop it, or give another path)")
            os.unlink(path)  # a stale socket file: its process ended without removing it
        self.path = path
        self.endpoint = f"{SCHEME}://{path}"
        self.uid = os.getuid()
        self.open_to_all = open_to_all
        self.max_bytes = max_bytes
        self.foreign_uid_dropped = 0  # datagrams from another user's process (the file's mode widened)
        self.closed = False
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            old = os.umask(0o177)  # the file is created 0600: no window in which another user may send
            try:
                self._sock.bind(path)
            finally:
                os.umask(old)
            if open_to_all:
                os.chmod(path, 0o666)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.setblocking(False)
        except OSError as exc:
            self._sock.close()
            raise ConfigError(field, endpoint, f"a unix:// path this process can bind ({exc.strerror})") from None
        self._bufsize = max_bytes + 1

    def fileno(self) -> int:
        return self._sock.fileno()

    def recv_multipart(self, flags: int = 0, copy: bool = True) -> list[bytes]:
        """[sender address, payload] of the next datagram from this user's processes; zmq.Again when none is
        queued (the others are dropped and counted on the way)."""
        while True:
            try:
                data, anc, _, addr = self._sock.recvmsg(self._bufsize, _ANC_BYTES, _NOWAIT)
            except BlockingIOError:
                raise zmq.Again() from None
            if not self.open_to_all and not self._own_user(anc):
                self.foreign_uid_dropped += 1
                continue
            return [addr.encode("latin-1") if isinstance(addr, str) else addr or b"", data]

    def _own_user(self, anc) -> bool:
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS and len(payload) >= _CREDS.size:
                uid = _CREDS.unpack_from(payload)[1]
                return uid == self.uid or uid == 0
        return False

    def send_multipart(self, frames: list, flags: int = 0) -> None:
        """Send frames[1] to the address frames[0]: zmq.Again when its queue is full, zmq.ZMQError when it is
        gone (as a ROUTER_MANDATORY socket raises for an unroutable reply)."""
        address, payload = frames
        try:
            self._sock.sendto(payload, _NOWAIT, address.decode("latin-1") if address[:1] != b"\0" else address)
        except BlockingIOError:
            raise zmq.Again() from None
        except OSError as exc:
            raise zmq.ZMQError(exc.errno, exc.strerror) from None

    def close(self, linger: int = 0) -> None:
        if self.closed:
            return
        self.closed = True
        self._sock.close()
        try:
            if stat.S_ISSOCK(os.lstat(self.path).st_mode):
                os.unlink(self.path)
        except OSError:
            pass


class DatagramClientSocket:
    """The robot's end: autobound to an abstract address of its own and connected to the solver's path, so the
    kernel delivers to it only the datagrams of the solver's socket. Connected lazily and again after the solver
    went away (a restarted solver binds a new socket at the same path), as a ZeroMQ socket reconnects."""

    def __init__(self, endpoint: str, max_bytes: int) -> None:
        self.path = unix_path(endpoint)
        self.max_bytes = max_bytes
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind("")  # Linux autobind: a unique abstract address, no file
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        self._sock.setblocking(False)
        self.connected = False
        self.reconnects = 0
        self._bufsize = max_bytes + 1
        self._connect()

    def _connect(self) -> bool:
        try:
            self._sock.connect(self.path)
        except OSError:
            return False
        self.connected = True
        self.reconnects += 1
        return True

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes, flags: int = 0) -> None:
        """One datagram to the solver: zmq.Again when it is not there (yet, or any more) or its queue is full."""
        if not self.connected and not self._connect():
            raise zmq.Again()
        try:
            self._sock.send(data, _NOWAIT)
        except BlockingIOError:
            raise zmq.Again() from None
        except OSError as exc:
            if exc.errno in _PEER_GONE:  # the solver's socket closed: connect again on the next send
                self.connected = False
                raise zmq.Again() from None
            raise

    def recv(self) -> bytes | None:
        """The next datagram from the solver, cut at max_bytes + 1 bytes; None when none is queued."""
        try:
            return self._sock.recv(self._bufsize, _NOWAIT)
        except BlockingIOError:
            return None
        except OSError as exc:
            if exc.errno in _PEER_GONE:
                self.connected = False
                return None
            raise

    def close(self, linger: int = 0) -> None:
        self._sock.close()

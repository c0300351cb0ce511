"""The solver link over Unix sequenced-packet sockets (``unix:///path``): one host, no ZeroMQ in between.

ZeroMQ hands every message to its I/O thread and from there to the kernel, and the receiver's I/O thread hands it
on again: four thread wake-ups a round trip before the other process is woken at all. A Unix socket goes from one
process's ``send`` to the other's ``recv`` through the kernel alone (docs/realtime.md, "One host: unix://", has
the two measured side by side). SOCK_SEQPACKET keeps each message whole, in order, one ``recv`` each, and gives
every robot a connection of its own: a robot's queue is its own (bounded by its socket buffer), where one datagram
socket would hold at most ``net.unix.max_dgram_qlen`` messages (10 by default) from all robots together. The
messages are the same bytes as over ZeroMQ (shared.protocol), so everything the two sides check stays as it is.

Who may talk (docs/auth.md). The solver's socket file is created 0600, so the kernel lets only processes of its own
user (and root) connect; the peer's credentials at connect (SO_PEERCRED, written by the kernel) are checked on both
ends as well, so a connection from another user is refused and counted even if the file's mode was widened, and the
robot talks only to a solver of its own user. No key is involved: another host cannot reach a Unix socket at all.
``auth = "none"`` (asked for by name) leaves the file open to every local user (0666) and the credentials
unchecked, with a warning.

Both classes keep the calls and the errors of the ZeroMQ sockets they stand in for (``zmq.Again`` when nothing is
queued or the peer's queue is full, ``zmq.ZMQError`` when the peer is gone), so the server and the robot's link read
both alike.
"""

from __future__ import annotations

import collections
import os
import select
import socket
import stat
import struct
import time

import zmq

from shared.errors import ConfigError

SCHEME = "unix"
PATH_MAX = 107  # bytes: Linux's sizeof(sockaddr_un.sun_path) - 1
_CREDS = struct.Struct("iII")  # struct ucred: pid, uid, gid
_NOWAIT = socket.MSG_DONTWAIT
_SEND_FLAGS = socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL
_BACKLOG = 64  # connections not yet accepted
_BUFFER = 1 << 18  # bytes of each connection's socket buffers (several hundred messages)
RETRY_NS = 10_000_000  # the robot tries to reach an absent solver at most every 10 ms


def is_unix(endpoint: str) -> bool:
    return endpoint.startswith(SCHEME + "://")


def unix_path(endpoint: str) -> str:
    return endpoint.partition("://")[2]


def peer_uid(sock: socket.socket) -> int:
    """The user id of the process at the other end of a connected Unix socket, as the kernel recorded it."""
    return _CREDS.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _CREDS.size))[1]


def _same_user(uid: int) -> bool:
    return uid == os.getuid() or uid == 0


def _in_use(path: str) -> bool:
    """True if a process listens on the socket at ``path`` now (a connection to it is not refused)."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        probe.connect(path)
        return True
    except OSError:  # refused (nobody listens: a stale file), or not a socket of this kind
        return False
    finally:
        probe.close()


class UnixServerSocket:
    """The solver's end: listening at the endpoint's path, a connection per robot, one message per packet. A
    message's "identity" names its connection, as a ROUTER's names its peer; replies go back on it.

    ``max_bytes``: the longest message accepted whole (a state's cap: server.max_message_bytes plus its world's);
    a longer one is received cut at ``max_bytes + 1`` bytes, so the decoder rejects it as too large.
    ``open_to_all``: auth = "none" (mode 0666, credentials unchecked). :meth:`fileno` is an epoll descriptor,
    readable while a connection or a message waits (a zmq.Poller waits on it as on a ZeroMQ socket)."""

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
                raise ConfigError(field, endpoint, "a unix:// path no running process listens on (another process "
                                  "serves this one: stop it, or give another path)")
            os.unlink(path)  # a stale socket file: its process ended without removing it
        self.path = path
        self.endpoint = f"{SCHEME}://{path}"
        self.open_to_all = open_to_all
        self.max_bytes = max_bytes
        self.foreign_uid_refused = 0  # connections from another user's process (the file's mode widened)
        self.connections_accepted = 0
        self.closed = False
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            old = os.umask(0o177)  # the file is created 0600: no window in which another user may connect
            try:
                self._listener.bind(path)
            finally:
                os.umask(old)
            if open_to_all:
                os.chmod(path, 0o666)
            self._listener.listen(_BACKLOG)
            self._listener.setblocking(False)
        except OSError as exc:
            self._listener.close()
            raise ConfigError(field, endpoint, f"a unix:// path this process can bind ({exc.strerror})") from None
        self._epoll = select.epoll()
        self._epoll.register(self._listener.fileno(), select.EPOLLIN)
        self._conns: dict[int, socket.socket] = {}  # by descriptor
        self._idents: dict[int, bytes] = {}  # descriptor -> identity
        self._by_ident: dict[bytes, socket.socket] = {}
        self._ready: collections.deque[int] = collections.deque()  # descriptors with a message maybe queued
        self._serial = 0
        self._bufsize = max_bytes + 1
        self._listen_fd = self._listener.fileno()

    def fileno(self) -> int:
        return self._epoll.fileno()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if not self.open_to_all and not _same_user(peer_uid(conn)):
                self.foreign_uid_refused += 1
                conn.close()
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _BUFFER)
            self._serial += 1
            ident = b"unix-%d" % self._serial
            fd = conn.fileno()
            self._conns[fd], self._idents[fd], self._by_ident[ident] = conn, ident, conn
            self._epoll.register(fd, select.EPOLLIN)
            self.connections_accepted += 1

    def _drop(self, fd: int) -> None:
        conn = self._conns.pop(fd, None)
        if conn is None:
            return
        self._by_ident.pop(self._idents.pop(fd), None)
        try:
            self._epoll.unregister(fd)
        except OSError:
            pass
        conn.close()

    def recv_multipart(self, flags: int = 0, copy: bool = True) -> list[bytes]:
        """[connection identity, payload] of the next queued message, the connections taken in turn; zmq.Again
        when none is queued. New connections are accepted (or refused) on the way; closed ones dropped."""
        ready = self._ready
        for _ in range(2):
            while ready:
                fd = ready.popleft()
                conn = self._conns.get(fd)
                if conn is None:
                    continue
                try:
                    data = conn.recv(self._bufsize, _NOWAIT)
                except BlockingIOError:
                    continue  # drained: off the ready list until epoll says so again
                except OSError:
                    self._drop(fd)
                    continue
                if not data:  # the peer closed its end
                    self._drop(fd)
                    continue
                ready.append(fd)  # maybe more queued: read again after the others' turn
                return [self._idents[fd], data]
            for fd, _ in self._epoll.poll(0):
                if fd == self._listen_fd:
                    self._accept()
                else:
                    ready.append(fd)
            if not ready:
                break
        raise zmq.Again()

    def send_multipart(self, frames: list, flags: int = 0) -> None:
        """Send frames[1] on the connection frames[0] names: zmq.Again when its buffer is full, zmq.ZMQError when
        it is gone (as a ROUTER_MANDATORY socket raises for an unroutable reply)."""
        ident, payload = frames
        conn = self._by_ident.get(ident)
        if conn is None:
            raise zmq.ZMQError(zmq.EHOSTUNREACH, "no such connection")
        try:
            conn.send(payload, _SEND_FLAGS)
        except BlockingIOError:
            raise zmq.Again() from None
        except OSError as exc:
            self._drop(conn.fileno())
            raise zmq.ZMQError(exc.errno, exc.strerror) from None

    def close(self, linger: int = 0) -> None:
        if self.closed:
            return
        self.closed = True
        for fd in list(self._conns):
            self._drop(fd)
        self._epoll.close()
        self._listener.close()
        try:
            if stat.S_ISSOCK(os.lstat(self.path).st_mode):
                os.unlink(self.path)
        except OSError:
            pass


class UnixClientSocket:
    """The robot's end: connected to the solver's path, its replies only on that connection. Connected lazily and
    again after the solver went away (a restarted solver listens at the same path), as a ZeroMQ socket reconnects;
    a solver of another user is refused (``foreign_uid_refused``) unless ``open_to_all``."""

    def __init__(self, endpoint: str, max_bytes: int, open_to_all: bool = False) -> None:
        self.path = unix_path(endpoint)
        self.max_bytes = max_bytes
        self.open_to_all = open_to_all
        self._sock: socket.socket | None = None
        self.foreign_uid_refused = 0
        self._bufsize = max_bytes + 1
        self._next_try_ns = 0  # while no solver listens: no connect attempt before this (time.monotonic_ns)
        self._connect()

    def _connect(self) -> bool:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            s.setblocking(False)
            s.connect(self.path)
            if not self.open_to_all and not _same_user(peer_uid(s)):
                self.foreign_uid_refused += 1
                raise ConnectionRefusedError
        except OSError:
            s.close()
            return False
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _BUFFER)
        self._sock = s
        return True

    def _lost(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def send(self, data: bytes, flags: int = 0) -> None:
        """One message to the solver: zmq.Again when it is not there (yet, or any more) or its queue is full. While
        no solver listens, a new connection (a socket and two system calls) is tried at most every RETRY_NS, not on
        every tick."""
        if self._sock is None:
            now = time.monotonic_ns()
            if now < self._next_try_ns:
                raise zmq.Again()
            if not self._connect():
                self._next_try_ns = now + RETRY_NS
                raise zmq.Again()
        try:
            self._sock.send(data, _SEND_FLAGS)
        except BlockingIOError:
            raise zmq.Again() from None
        except OSError:  # the solver's end closed: connect again on the next send
            self._lost()
            raise zmq.Again() from None

    def recv(self) -> bytes | None:
        """The next message from the solver, cut at max_bytes + 1 bytes; None when none is queued."""
        if self._sock is None:
            return None
        try:
            data = self._sock.recv(self._bufsize, _NOWAIT)
        except BlockingIOError:
            return None
        except OSError:
            self._lost()
            return None
        if not data:  # the solver closed its end
            self._lost()
            return None
        return data

    def wait(self, timeout_s: float) -> bool:
        """Sleep until a message may be there, at most ``timeout_s``; whether one may be."""
        if self._sock is None:
            if timeout_s > 0:
                select.select([], [], [], timeout_s)
            return False
        return bool(select.select([self._sock], [], [], max(timeout_s, 0.0))[0])

    def close(self, linger: int = 0) -> None:
        self._lost()

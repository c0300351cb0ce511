"""The CURVE handshake of every endpoint that serves clients (the solver's and the robot's live-goal endpoint): the
ZAP handler that lets only the listed public keys in, and the count of the clients it refused."""

from __future__ import annotations

import asyncio
import itertools
import logging
import os
import threading

import zmq
from zmq.auth.base import Authenticator
from zmq.utils.monitor import parse_monitor_message

log = logging.getLogger(__name__)

HANDSHAKE_FAILURES = {zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL: "no_detail", zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
                      "protocol", zmq.EVENT_HANDSHAKE_FAILED_AUTH: "auth"}


def handshake_monitor(socket: zmq.Socket) -> zmq.Socket:
    """A monitor socket on ``socket`` reporting failed handshakes (CURVE refusals) only."""
    mask = 0
    for event in HANDSHAKE_FAILURES:
        mask |= event
    return socket.get_monitor_socket(mask)


def count_handshake_failures(monitor: zmq.Socket, counts: dict[str, int], hints: dict[str, str] | None = None,
                             warn: bool = True) -> int:
    """Read the monitor's pending events into ``counts`` (by kind); returns how many were read. Never blocks.

    ``hints``: by kind, what to do about it, added to the WARNING of the first refusal of that kind (an unlisted
    key on a fresh store is how a robot on another host shows up: the line says which command lists it).
    ``warn=False``: count only (a client's own monitor, which words its refusals itself)."""
    n = 0
    while monitor.getsockopt(zmq.EVENTS) & zmq.POLLIN:  # (cheaper than a recv raising zmq.Again every turn)
        try:
            frames = monitor.recv_multipart(zmq.NOBLOCK)
        except zmq.Again:
            return n
        event = parse_monitor_message(frames)["event"]
        kind = HANDSHAKE_FAILURES.get(event, str(event))
        counts[kind] = counts.get(kind, 0) + 1
        n += 1
        if not warn:
            continue
        total = sum(counts.values())
        hint = hints.get(kind) if hints and counts[kind] == 1 else None
        if hint:
            log.warning("a client was refused in the handshake (%s; %d in all): %s", kind, total, hint)
        elif n <= 5 or total % 1000 == 0:
            log.warning("a client was refused in the handshake (%s; %d in all)", kind, total)
    return n


class HandshakeMonitor:
    """A socket's failed handshakes (CURVE refusals), counted by kind into ``counts`` as they are read: the solver's
    (its clients refused, with ``hints``) and a robot's (its own refusal by the solver, ``warn=False``) alike.
    :meth:`read` never blocks; :meth:`stop` ends the watch (after what is pending when ``read_last``)."""

    def __init__(self, socket: zmq.Socket, counts: dict[str, int], hints: dict[str, str] | None = None,
                 warn: bool = True) -> None:
        self.socket = socket
        self.counts = counts
        self.hints = hints or {}
        self.warn = warn
        self.monitor: zmq.Socket | None = handshake_monitor(socket)

    def read(self) -> dict[str, int]:
        """The counts, after reading the pending events (none once stopped)."""
        if self.monitor is not None:
            count_handshake_failures(self.monitor, self.counts, self.hints, self.warn)
        return self.counts

    def stop(self, read_last: bool = False) -> None:
        if self.monitor is None:
            return
        if read_last:
            self.read()
        try:
            self.socket.disable_monitor()
        except zmq.ZMQError:
            pass
        self.monitor.close(linger=0)
        self.monitor = None


def refusal_hints(location: str, role: str, auth_setting: str) -> dict[str, str]:
    """What to do about a refused handshake, by kind, for a server that accepts the ``role`` keys in ``location``
    (shared.keystore's roles: "robot" for the solver, "goal_client" for the live-goal endpoint)."""
    return {
        "auth": f"its key is not listed in {location}; for a {role} on another host run simppi-keys authorize "
                f"{role} FILE here (FILE: its {role}.key, from simppi-keys export {role} there)",
        "protocol": f"a client without CURVE; this endpoint is authenticated, so give the {role} the same auth "
                    f"setting ({auth_setting} = \"none\" only on both sides)",
    }


_pipes = itertools.count()


class ZapHandler:
    """ZeroMQ's ZAP handler (RFC 27) for one context, in a thread of its own: pyzmq's ``Authenticator`` decides
    (the CURVE public keys in ``location``, for ``domain``), this thread receives the requests and sends its
    answers, through a plain ``zmq.Poller``.

    pyzmq's own ThreadAuthenticator polls through an asyncio poller in its thread, on sockets made outside that
    loop, a use that pyzmq issue 1558 reports as prone to missed wake-ups; its ``stop()`` then joins the thread
    without a limit. A missed wake-up would leave a robot's handshake unanswered or a shutdown waiting forever (a CI
    run hung, without a trace, in the first CURVE test, which used it). Here a stop message on an inproc pipe ends
    the thread, and ``stop`` waits at most ``timeout_s``.

    The folder of accepted keys is read again when it has changed (one listing of it per handshake): a robot or
    goal client that lists its key after this server started (shared.keystore: on one host, a robot started after
    the solver) is let in at its next try, without a restart."""

    def __init__(self, context: zmq.Context, location: str, domain: str = "*", log: logging.Logger | None = None):
        self.log = log or logging.getLogger("simppi.zap")
        self.answered = 0
        self._auth = Authenticator(context, log=self.log)
        self._domain, self.location = domain, location
        self._listed = self._listing()
        self._auth.configure_curve(domain=domain, location=location)
        self._endpoint = f"inproc://simppi.zap.stop.{next(_pipes)}"
        self._stop = context.socket(zmq.PAIR)
        self._stop.linger = 0
        self._stop.bind(self._endpoint)
        self._ready = threading.Event()
        self._failed: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(context,), name="simppi-zap", daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0) or self._failed is not None:
            self.stop()
            raise RuntimeError(f"the ZAP handler did not start: {self._failed!r}")

    def _run(self, context: zmq.Context) -> None:
        pipe = context.socket(zmq.PAIR)
        pipe.linger = 0
        loop = asyncio.new_event_loop()  # runs pyzmq's handle_zap_message coroutine; never polls a socket
        try:
            pipe.connect(self._endpoint)
            self._auth.start()  # binds inproc://zeromq.zap.01 in this thread, which alone uses the socket
        except zmq.ZMQError as exc:  # another ZAP handler in this context
            self._failed = exc
            self._ready.set()
            pipe.close()
            loop.close()
            return
        poller = zmq.Poller()
        poller.register(pipe, zmq.POLLIN)
        poller.register(self._auth.zap_socket, zmq.POLLIN)
        self._ready.set()
        try:
            while True:
                events = dict(poller.poll())
                if pipe in events:
                    return
                if self._auth.zap_socket in events:
                    msg = self._auth.zap_socket.recv_multipart()
                    try:
                        self._reload_if_changed()
                        loop.run_until_complete(self._auth.handle_zap_message(msg))
                        self.answered += 1
                    except Exception:  # a request it cannot answer must not end the handler
                        self.log.exception("ZAP request not handled")
        finally:
            self._auth.stop()
            pipe.close()
            loop.close()

    def _listing(self) -> tuple:
        """The folder's key files, each with its inode and mtime: a change of any (a file added, removed or replaced)
        changes it. (The folder's own mtime alone would miss two changes within the kernel's coarse clock tick.)"""
        try:
            with os.scandir(self.location) as it:
                return tuple(sorted((e.name, e.inode(), e.stat().st_mtime_ns) for e in it if e.name.endswith(".key")))
        except OSError:  # gone: the keys loaded last stay in force
            return ()

    def _reload_if_changed(self) -> None:
        """Read the folder of accepted keys again if a file was added, removed or replaced since the last read."""
        listing = self._listing()
        if listing != self._listed:
            self._listed = listing
            self._auth.configure_curve(domain=self._domain, location=self.location)
            self.log.info("reloaded the accepted keys in %s (%d)", self.location,
                          len(self._auth.certs.get(self._domain, {})))

    def stop(self, timeout_s: float = 2.0) -> None:
        """End the thread (waits at most ``timeout_s``; the thread is a daemon). Idempotent."""
        if self._stop is None:
            return
        try:
            self._stop.send(b"", zmq.NOBLOCK)
        except zmq.ZMQError:
            pass
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.log.warning("the ZAP handler did not stop within %.1f s", timeout_s)
        self._stop.close()
        self._stop = None

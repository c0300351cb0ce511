"""The robot's end of the ZeroMQ link: a DEALER socket that sends states and collects commands by deadline.

The robot never blocks on the network past its deadline: sends are non-blocking (a full or unconnected queue
counts as a failed send), and waiting uses ``select`` on the socket's file descriptor for sub-millisecond timeouts.

With CURVE keys (``robot.curve_secret_key``, ``robot.curve_server_key``) the link is authenticated and encrypted:
the handshake succeeds only with the solver holding the secret of the given server key, so the robot talks to its
own solver only (and that solver accepts this robot only if its public key is listed there).
"""

from __future__ import annotations

import select
import time
from typing import Callable, NamedTuple, Protocol

import zmq
from zmq import zmq_poll as _zmq_poll

from shared.handshake import HandshakeMonitor
from shared.unix_link import UnixClientSocket, is_unix
from shared.protocol import DOF, CommandMsg, CurveKeys, Reject, RejectCounter, StateMsg, decode, encode_state
from shared.protocol import encode_state_fields

# pyzmq's option and flag names are enums whose ``&`` and wrapping run in Python (about 2 us a use here): the
# tick's path uses their plain integers
_EVENTS, _RCVMORE, _NOBLOCK = int(zmq.EVENTS), int(zmq.RCVMORE), int(zmq.NOBLOCK)


class Collected(NamedTuple):
    """Commands received while waiting for one seq."""

    on_time: CommandMsg | None  # the newest command for the awaited seq or a newer one, if one came by the deadline
    late: CommandMsg | None  # the newest command for an earlier seq that came meanwhile


class Link(Protocol):
    """What RobotLoop needs of its link to the solver: SolverLink here (ZeroMQ), or an in-process link to a planner
    in the same process (harness.inprocess_link, lockstep; the robot side never imports the solver side)."""

    received: int  # valid commands received
    send_failed: int  # sends refused (solver not connected, queue full)
    rejects: RejectCounter  # messages received and rejected

    def send(self, state: StateMsg) -> bool: ...

    def collect(self, seq: int, deadline_ns: int,
                on_receive: Callable[[CommandMsg, int], bool]) -> Collected: ...

    def close(self) -> None: ...


class _Collecting:
    """What both links do alike: send a state's bytes, and collect commands by deadline (``_drain``,
    ``_readable`` and ``_send_bytes`` are the transport's)."""

    max_bytes: int
    dof: int

    def send(self, state: StateMsg) -> bool:
        """Send without blocking; False (and counted) when the solver is not connected or its queue is full."""
        return self._send_bytes(encode_state(state))

    def send_state(self, seq: int, t_send_ns: int, q, dq, goal_pos, goal_quat, goal_id: int, goal_vel, run: int,
                   world_rows, world_rev: int) -> bool:
        """:meth:`send` from the state's fields, without building a StateMsg (the 1 kHz tick's path)."""
        return self._send_bytes(encode_state_fields(seq, t_send_ns, q, dq, goal_pos, goal_quat, goal_id, goal_vel,
                                                    run, world_rows, world_rev))

    def collect(self, seq: int, deadline_ns: int, on_receive) -> Collected:
        """Wait until a command for ``seq`` or a newer one arrives, or ``deadline_ns`` (monotonic) passes.

        ``on_receive(command, t_recv_ns)`` is called for every valid command (for latency accounting) and returns
        whether it is usable (e.g. not from a future or too-old seq). Every command queued when one for ``seq`` or
        newer is found is read too, so the newest usable one is returned: ``on_time`` the newest with seq >=
        ``seq``, ``late`` the newest older one.
        """
        late = on_time = None
        while True:
            for cmd, t_recv in self._drain():
                if not on_receive(cmd, t_recv):
                    continue
                if cmd.seq >= seq:
                    if on_time is None or cmd.seq > on_time.seq:
                        on_time = cmd
                elif late is None or cmd.seq > late.seq:
                    late = cmd
            if on_time is not None:
                return Collected(on_time, late)
            remaining = (deadline_ns - time.monotonic_ns()) / 1e9
            if remaining <= 0:
                return Collected(None, late)
            self._readable(remaining)

    def _accept_frame(self, frame: bytes):
        """The command in one received message, or None (the rejection counted)."""
        decoded = decode(frame, "command", self.max_bytes, self.dof)
        if decoded.message is None:
            self.rejects.add(decoded.reason, decoded.detail)
            return None
        self.received += 1
        return decoded.message


class SolverLink(_Collecting):
    """DEALER socket connected to the solver's ROUTER."""

    def __init__(self, endpoint: str, max_bytes: int = 1024, context: zmq.Context | None = None,
                 curve: tuple[CurveKeys, bytes] | None = None, wait_spin_us: float = 0.0, dof: int = DOF) -> None:
        """``curve``: (this robot's key pair, the solver's public key), or None for plain TCP. ``wait_spin_us``
        (robot.wait_spin_us): busy-check the socket this long before sleeping in select. ``dof``: the arm's joint
        count (cfg.model.dof); a command with another is rejected (wrong_dof)."""
        self.spin_ns = int(wait_spin_us * 1e3)
        self.context = context or zmq.Context.instance()
        self.socket = self.context.socket(zmq.DEALER)
        if curve is not None:
            keys, server_public = curve
            self.socket.curve_secretkey = keys.secret
            self.socket.curve_publickey = keys.public
            self.socket.curve_serverkey = server_public
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.IMMEDIATE, 1)  # queue nothing for a solver that is not connected
        self.socket.setsockopt(zmq.SNDHWM, 8)
        self.socket.setsockopt(zmq.RCVHWM, 256)
        self.socket.setsockopt(zmq.MAXMSGSIZE, 64 * 1024)  # a peer sending more is disconnected by ZeroMQ
        # CURVE: failed handshakes with the solver (its refusal of this robot's key), read while waiting for the first
        # answer only (refusals), then closed (stop_monitor): nothing of it is on the tick
        self.handshake_refusals: dict[str, int] = {}
        self._handshakes = HandshakeMonitor(self.socket, self.handshake_refusals, warn=False) \
            if curve is not None else None
        self.socket.connect(endpoint)
        self.fd = self.socket.getsockopt(zmq.FD)
        self._poll_list = [(self.socket, zmq.POLLIN)]
        self.max_bytes = max_bytes
        self.dof = dof
        self.rejects = RejectCounter("robot")
        self.send_failed = 0
        self.received = 0

    def refusals(self) -> dict[str, int]:
        """The failed CURVE handshakes with the solver so far, by kind (shared.handshake: "auth" when the solver does
        not list this robot's key). Never blocks."""
        if self._handshakes is not None:
            self._handshakes.read()
        return self.handshake_refusals

    def stop_monitor(self) -> None:
        """Stop watching the handshakes (served: the start-up wait is over)."""
        if self._handshakes is not None:
            self._handshakes.stop()

    def close(self) -> None:
        self.stop_monitor()
        self.socket.close(linger=0)

    def _send_bytes(self, data: bytes) -> bool:
        try:
            self.socket.send(data, _NOBLOCK)
            return True
        except zmq.Again:
            pass
        # ZeroMQ throttles command processing inside send, so the pipe's credit from the I/O thread can lag when
        # sends come faster than about 1 ms apart and the high-water mark looks reached: reading ZMQ_EVENTS
        # processes the pending commands; a second refusal is real back-pressure (solver gone or stalled).
        self.socket.get(_EVENTS)
        try:
            self.socket.send(data, _NOBLOCK)
            return True
        except zmq.Again:
            self.send_failed += 1
            return False

    def _queued(self) -> bool:
        """A message is queued now: zmq_poll at timeout 0 on a list built once. It reads ZMQ_EVENTS inside (ZMQ_FD
        is edge-triggered: asked before every sleep on the descriptor), without the enum that pyzmq's
        ``get(EVENTS)`` wraps its answer in (1.9-2.1 us against 3.4 a call on dev)."""
        return bool(_zmq_poll(self._poll_list, 0))

    def _readable(self, timeout_s: float) -> bool:
        if self._queued():
            return True
        if self.spin_ns and timeout_s > 0:  # robot.wait_spin_us: busy-check first, then sleep for the rest
            start = time.monotonic_ns()
            spin_ns = min(self.spin_ns, int(timeout_s * 1e9))
            while time.monotonic_ns() - start < spin_ns:
                if self._queued():
                    return True
            timeout_s -= spin_ns / 1e9
        if timeout_s > 0:
            select.select([self.fd], [], [], timeout_s)
        return self._queued()

    def _drain(self):
        """Yield every valid command now queued; bad ones are counted and dropped."""
        sock = self.socket
        # asked first whether a message is queued: an empty queue costs no zmq.Again (raising and catching it was
        # the drain's largest cost, twice a tick)
        while self._queued():
            try:
                frame = sock.recv(_NOBLOCK)
            except zmq.Again:
                return
            if sock.get(_RCVMORE):  # a command is one frame; anything else is one rejected message
                parts = 1
                while True:
                    sock.recv(_NOBLOCK)
                    parts += 1
                    if not sock.get(_RCVMORE):
                        break
                self.rejects.add(Reject.NOT_MSGPACK, f"{parts} frames, expected 1")
                continue
            cmd = self._accept_frame(frame)
            if cmd is not None:
                yield cmd, time.monotonic_ns()



class UnixLink(_Collecting):
    """The robot's end of a ``unix://`` solver link (shared.unix_link: one host, one packet per message, no
    ZeroMQ): the same sends, deadlines and checks as :class:`SolverLink`. Who may answer is the kernel's to say: the
    link is one connection to the solver's path, checked to be a process of this user."""

    def __init__(self, endpoint: str, max_bytes: int = 1024, wait_spin_us: float = 0.0, dof: int = DOF,
                 open_to_all: bool = False) -> None:
        self.spin_ns = int(wait_spin_us * 1e3)
        self.socket = UnixClientSocket(endpoint, max_bytes, open_to_all=open_to_all)
        self.max_bytes = max_bytes
        self.dof = dof
        self.rejects = RejectCounter("robot")
        self.send_failed = 0
        self.received = 0
        self.handshake_refusals: dict[str, int] = {}

    def refusals(self) -> dict[str, int]:
        """No handshake to refuse; a solver of another user counts as an "auth" refusal (it is not talked to)."""
        if self.socket.foreign_uid_refused:
            self.handshake_refusals["auth"] = self.socket.foreign_uid_refused
        return self.handshake_refusals

    def stop_monitor(self) -> None:
        pass

    def close(self) -> None:
        self.socket.close()

    def _send_bytes(self, data: bytes) -> bool:
        try:
            self.socket.send(data)
            return True
        except zmq.Again:  # the solver not there (yet, or any more) or its queue full
            self.send_failed += 1
            return False

    def _readable(self, timeout_s: float) -> bool:
        sock = self.socket
        if self.spin_ns and timeout_s > 0:  # robot.wait_spin_us: busy-check first, then sleep for the rest
            start = time.monotonic_ns()
            spin_ns = min(self.spin_ns, int(timeout_s * 1e9))
            while time.monotonic_ns() - start < spin_ns:
                if sock.wait(0.0):
                    return True
            timeout_s -= spin_ns / 1e9
        return sock.wait(timeout_s)

    def _drain(self):
        """Yield every valid command now queued; bad ones are counted and dropped."""
        recv = self.socket.recv
        while (frame := recv()) is not None:
            cmd = self._accept_frame(frame)
            if cmd is not None:
                yield cmd, time.monotonic_ns()


def open_link(endpoint: str, max_bytes: int = 1024, curve: tuple[CurveKeys, bytes] | None = None,
              wait_spin_us: float = 0.0, dof: int = DOF, open_to_all: bool = False) -> SolverLink | UnixLink:
    """The link for ``endpoint``: :class:`UnixLink` for ``unix://`` (no CURVE there: the kernel checks who may
    connect; ``open_to_all``: robot.auth = "none", a solver of any user), else :class:`SolverLink` over ZeroMQ."""
    if is_unix(endpoint):
        return UnixLink(endpoint, max_bytes, wait_spin_us=wait_spin_us, dof=dof, open_to_all=open_to_all)
    return SolverLink(endpoint, max_bytes, curve=curve, wait_spin_us=wait_spin_us, dof=dof)

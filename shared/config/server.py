"""[server]: the solver process (read by the solver side)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.config.checks import _check_auth, _check_endpoint, _check_key_pair, _check_number
from shared.errors import ConfigError


@dataclass(frozen=True)
class ServerConfig:
    """The solver process."""

    endpoint: str = "tcp://127.0.0.1:5555"  # bound by the solver, connected to by the robot
    device: str = "auto"  # "auto" (cuda:0 if present, else cpu), "cpu" or "cuda:N"
    budget_us: float = 1000.0  # a solve longer than this is counted as over budget [us]
    max_message_bytes: int = 1024  # larger messages are rejected unread
    # ZeroMQ CURVE (docs/auth.md), on by default: "curve" takes the solver's pair and the robots it
    # accepts from the key store (shared.keystore: keys_dir, else $SIMPPI_KEYS, else ~/.config/simppi/keys; made on
    # first use) unless the two key files below are set; "none" serves plain ZeroMQ to anyone, with a warning.
    auth: str = "curve"
    keys_dir: str = ""
    # Explicit key files instead of the store: the solver's secret key file (simppi-keygen writes NAME.key and
    # NAME.key_secret) and a directory of the robot public keys (*.key) it accepts. Both or neither.
    curve_secret_key: str = ""
    curve_authorized_keys: str = ""
    # Fault injection, for tests only: drop the reply to every n-th solve; hold the reply to every m-th solve
    # back by inject_delay_ms; at most inject_max_faults of each (0 = no limit). 0 = off.
    inject_drop_every: int = 0
    inject_delay_every: int = 0
    inject_delay_ms: float = 0.0
    inject_max_faults: int = 0
    # Sessions belong to the client that opened them (docs/protocol.md): another client takes over only after
    # the live one has sent nothing valid for this long [s]. A restarted robot waits this long, then is served.
    session_takeover_s: float = 0.5
    # Receiving: at most read_budget messages are read per solve, and at most client_decodes of one client are
    # decoded (past that only its newest is kept), so a flood neither starves the robot nor costs unbounded work.
    # ZeroMQ's ROUTER takes messages from its peers in turn, so the robot's state is among the first read; a
    # larger budget only lets a flood take more of the solver's time (scripts/bench_flood.py, BENCHMARKS.md).
    read_budget: int = 32
    client_decodes: int = 4
    # Before each blocking wait for the next state, busy-poll the socket this long [us]: a core to spare buys a
    # lower wake-up latency than the blocking poll's (BENCHMARKS.md, "Realtime round trip by hop"). 0 = block at
    # once (the default: on a machine with few cores a spinning solver starves the robot).
    poll_spin_us: float = 0.0
    # Robots served at once (docs/fleet.md): each its own session, and the states that arrived
    # for one turn solved as one batched solve (solver_side/fleet.py). 1 = one robot, the single-robot solve.
    robots: int = 1

    def __post_init__(self) -> None:
        s = "server"
        _check_number(s, "poll_spin_us", self.poll_spin_us, 0.0, 1_000_000.0)
        _check_number(s, "robots", self.robots, 1, 64, integer=True)
        _check_number(s, "session_takeover_s", self.session_takeover_s, 0.0, 3600.0, lo_open=True)
        _check_number(s, "read_budget", self.read_budget, 1, 1 << 20, integer=True)
        _check_number(s, "client_decodes", self.client_decodes, 1, self.read_budget if isinstance(
            self.read_budget, int) else None, integer=True)
        _check_endpoint(s, self.endpoint, wildcard_port=True)
        _check_key_pair(s, "curve_secret_key", self.curve_secret_key, "curve_authorized_keys",
                        self.curve_authorized_keys)
        _check_auth(s, "auth", self.auth, self.keys_dir, ("curve_secret_key", self.curve_secret_key))
        _check_number(s, "inject_drop_every", self.inject_drop_every, 0, integer=True)
        _check_number(s, "inject_delay_every", self.inject_delay_every, 0, integer=True)
        _check_number(s, "inject_delay_ms", self.inject_delay_ms, 0.0, 60_000.0)
        _check_number(s, "inject_max_faults", self.inject_max_faults, 0, integer=True)
        if self.inject_delay_every and not self.inject_delay_ms > 0:
            raise ConfigError("server.inject_delay_ms", self.inject_delay_ms,
                              "a delay > 0 [ms] when server.inject_delay_every is set")
        if not isinstance(self.device, str) or not (
            self.device in ("auto", "cpu", "cuda")
            or (self.device.startswith("cuda:") and self.device[5:].isdigit())
        ):
            raise ConfigError("server.device", self.device, "'auto', 'cpu', 'cuda' or 'cuda:N'")
        _check_number(s, "budget_us", self.budget_us, 0.0, lo_open=True)
        _check_number(s, "max_message_bytes", self.max_message_bytes, 64, 1 << 20, integer=True)


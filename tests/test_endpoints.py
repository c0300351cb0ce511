"""ipc:// for one host: validated in the configuration, served by the real server to the real robot link, and a
path in use refused as a TCP port in use is (shared.endpoints)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from robot_side.link import SolverLink
from shared.config import IPC_PATH_MAX, load_config
from shared.endpoints import ipc_in_use
from shared.errors import ConfigError
from shared.protocol import StateMsg
from solver_side.server import SolverServer
from solver_side.stub_planner import StubPlanner
from tests.conftest import PLAIN


@pytest.fixture
def ipc_dir():
    with tempfile.TemporaryDirectory(prefix="simppi-", dir="/tmp") as d:  # short: a Unix socket path <= 107 bytes
        yield Path(d)


def _server(endpoint: str, ctx: zmq.Context) -> SolverServer:
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN])
    return SolverServer(cfg, StubPlanner(ddq=np.arange(7.0)), context=ctx)


def _state(seq: int) -> StateMsg:
    return StateMsg(seq=seq, t_send_ns=time.monotonic_ns(), q=np.zeros(7), dq=np.zeros(7), goal_pos=[0.5, 0.0, 0.5],
                    goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0, run=1)


def _answered(server: SolverServer, link: SolverLink, seq: int) -> np.ndarray:
    """Send state ``seq`` until it is sent, serve it, return the ddq of the command collected for it."""
    end = time.monotonic() + 10
    while not link.send(_state(seq)):
        assert time.monotonic() < end, "the link never connected"
        time.sleep(0.01)
    while server.solves < seq and time.monotonic() < end:
        server.serve_once(50)
    got = link.collect(seq, time.monotonic_ns() + 5_000_000_000, lambda cmd, t: True)
    assert got.on_time is not None and got.on_time.seq == seq
    return got.on_time.ddq


def test_ipc_endpoints_are_validated():
    """ipc:// paths pass for both sides, '*' only for the solver (which binds); a path over the Unix limit, or an
    empty one, is a ConfigError naming the field and what is valid."""
    assert load_config(overrides=['server.endpoint="ipc:///tmp/simppi.ipc"',
                                  'robot.endpoint="ipc:///tmp/simppi.ipc"']).robot.endpoint == "ipc:///tmp/simppi.ipc"
    assert load_config(overrides=['server.endpoint="ipc://*"']).server.endpoint == "ipc://*"
    long = "ipc:///tmp/" + "x" * IPC_PATH_MAX
    for field, value in (("server.endpoint", long), ("robot.endpoint", long), ("robot.endpoint", "ipc://*"),
                         ("server.endpoint", "ipc://")):
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as info:
            load_config(overrides=[f'{field}="{value}"'])
        assert "ipc" in info.value.valid or "endpoint" in info.value.valid


def test_server_answers_the_robot_link_over_ipc(ipc_dir):
    """The real server and the real robot link over an ipc:// socket: a state is answered with the planner's ddq."""
    ctx = zmq.Context()
    server = _server(f"ipc://{ipc_dir}/solver.ipc", ctx)
    link = SolverLink(server.endpoint, context=ctx)
    try:
        assert server.endpoint == f"ipc://{ipc_dir}/solver.ipc"
        np.testing.assert_array_equal(_answered(server, link, 1), np.arange(7.0))
        assert server.summary()["rejected"] == 0
    finally:
        link.close()
        server.close()
        ctx.destroy(linger=0)


def test_an_ipc_path_in_use_is_refused_and_the_running_server_keeps_its_robot(ipc_dir):
    """A second server on a running one's ipc path is a ConfigError (ZeroMQ would silently take the path over),
    and the first goes on answering; once it is closed its stale file is bound again."""
    ctx = zmq.Context()
    endpoint = f"ipc://{ipc_dir}/solver.ipc"
    first = _server(endpoint, ctx)
    link = SolverLink(endpoint, context=ctx)
    try:
        _answered(first, link, 1)
        assert ipc_in_use(endpoint)
        with pytest.raises(ConfigError, match="server.endpoint") as info:
            _server(endpoint, ctx)
        assert "no running process listens" in info.value.valid
        _answered(first, link, 2)  # still the robot's solver, and nothing was counted against it
        assert first.summary()["curve_refused"] == 0 and first.summary()["rejected"] == 0
    finally:
        link.close()
        first.close()
    try:
        end = time.monotonic() + 5  # ZeroMQ closes a listener in its I/O thread, soon after close()
        while ipc_in_use(endpoint) and time.monotonic() < end:
            time.sleep(0.01)
        assert not ipc_in_use(endpoint)
        again = _server(endpoint, ctx)  # a file left behind, if any, is replaced
        again.close()
    finally:
        ctx.destroy(linger=0)


def test_an_ipc_path_in_a_missing_folder_is_a_config_error(ipc_dir):
    """Binding ipc:// in a folder that does not exist names server.endpoint and the reason, no traceback."""
    ctx = zmq.Context()
    try:
        with pytest.raises(ConfigError, match="server.endpoint") as info:
            _server(f"ipc://{ipc_dir}/missing/solver.ipc", ctx)
        assert "can bind" in info.value.valid
    finally:
        ctx.destroy(linger=0)

"""Two hosts: the solver and the robot in separate network namespaces joined by a veth pair, optionally with netem
delay and loss on both ends. Needs `ip netns` (root or CAP_SYS_ADMIN + CAP_NET_ADMIN) and, for the netem test, the
sch_netem qdisc; where either is missing the test skips and says why."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess

import pytest

from tests.test_faults import read, solver_summary, start_robot, start_solver

SOLVER_IP, ROBOT_IP = "10.77.0.1", "10.77.0.2"
NETEM = ("delay", "0.3ms", "0.2ms", "loss", "2%")  # the link: 0.3 +- 0.2 ms, 2 % loss, each direction


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def _must(proc: subprocess.CompletedProcess, what: str) -> None:
    if proc.returncode != 0:
        raise RuntimeError(f"{what}: {proc.stderr.strip() or proc.stdout.strip()}")


@pytest.fixture
def two_hosts(request):
    """(solver prefix, robot prefix): commands run in namespaces 'solver' and 'robot' joined by a veth pair."""
    netem = getattr(request, "param", False)
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) to make network namespaces")
    tag = f"simppi{os.getpid()}"
    ns_s, ns_r = f"{tag}s", f"{tag}r"
    made = []
    try:
        for ns in (ns_s, ns_r):
            p = _ip("netns", "add", ns)
            if p.returncode != 0:
                pytest.skip(f"network namespaces cannot be made here: `ip netns add` says: {p.stderr.strip()}")
            made.append(ns)
        _must(_ip("link", "add", f"{tag}a", "netns", ns_s, "type", "veth", "peer", "name", f"{tag}b", "netns",
                  ns_r), "veth pair")
        for ns, dev, ip in ((ns_s, f"{tag}a", SOLVER_IP), (ns_r, f"{tag}b", ROBOT_IP)):
            _must(_ip("-n", ns, "addr", "add", f"{ip}/24", "dev", dev), "address")
            _must(_ip("-n", ns, "link", "set", dev, "up"), "link up")
            _must(_ip("-n", ns, "link", "set", "lo", "up"), "lo up")
            if netem:
                p = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem",
                                    *NETEM], capture_output=True, text=True, timeout=30)
                if p.returncode != 0:
                    pytest.skip(f"netem is not available here (`tc qdisc add ... netem` says: "
                                f"{p.stderr.strip() or p.stdout.strip()}; the kernel lacks sch_netem)")
        yield ("ip", "netns", "exec", ns_s), ("ip", "netns", "exec", ns_r)
    finally:
        for ns in made:
            _ip("netns", "del", ns)


def test_two_hosts_over_a_veth_pair(two_hosts, tmp_path):
    """Lockstep across two network namespaces (separate network stacks, a veth link): every tick gets its command."""
    solver_ns, robot_ns = two_hosts
    endpoint = f"tcp://{SOLVER_IP}:5555"
    solver = start_solver("tcp://*:5555", tmp_path / "solver.json", prefix=solver_ns)
    try:
        robot = start_robot(endpoint, tmp_path, "lockstep", 0.3, prefix=robot_ns)
        robot.finish(None)
        assert robot.p.returncode == 0, "".join(robot.lines[-20:])
    finally:
        solver.finish(signal.SIGTERM)
    s, _ = read(tmp_path, "robot")
    assert s["robot"]["on_time_commands"] == 299 and solver_summary(tmp_path / "solver.json")["solves"] == 300


@pytest.mark.parametrize("two_hosts", [True], indirect=True)
def test_two_hosts_with_netem_delay_and_loss_still_converge(two_hosts, tmp_path):
    """Realtime across the namespaces with netem 0.3 +- 0.2 ms delay and 2 % loss each way: the arm still reaches
    the Fig. 11 goal, every tick is on time or a counted miss, and what the solver sent minus what the robot
    received is the replies lost on the link."""
    solver_ns, robot_ns = two_hosts
    solver = start_solver("tcp://*:5555", tmp_path / "solver.json", prefix=solver_ns)
    try:
        robot = start_robot(f"tcp://{SOLVER_IP}:5555", tmp_path, "realtime", 10.0, "robot.watchdog_ms=20",
                            'robot.scheme="wait"',
                            prefix=robot_ns)
        robot.finish(None)
        assert robot.p.returncode in (0, 3), "".join(robot.lines[-20:])  # 3: braked on a lossy link
    finally:
        solver.finish(signal.SIGTERM)
    s, _ = read(tmp_path, "robot")
    r, sv = s["robot"], solver_summary(tmp_path / "solver.json")
    assert s["goals"][0]["converged"] and s["joint_limit_violations"] == 0
    assert r["on_time_commands"] + r["deadline_misses"] == r["ticks"] - 1
    assert r["received"] <= sv["replies_sent"] and sv["solves"] + sv["stale_dropped"] <= r["ticks"]
    assert r["rtt_us"]["count"] <= r["received"]

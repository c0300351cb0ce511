"""Shared fixtures: the robot model, the Warp devices to test on, fresh random generators, and a key store of the
session's own."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

from shared.keystore import KEYS_ENV, KeyStore
from shared.robot_model import RobotModel


# Kernel-vs-reference tolerances (float64 on the CPU: the two agree to about 1e-13 relative). Tight enough that
# a float32 port (about 1e-7 relative) or a systematic 1e-6 error in any cost fails.
COST_RTOL = 1e-10  # per-sample S_n and S~_n, per-term totals (relative)
TERM_ATOL = 1e-9  # per-term totals near zero (absolute)
WEIGHT_ATOL = 1e-10  # normalised weights of eq. 25 (absolute, they lie in [0, 1])
U_ATOL = 1e-10  # u* [rad/s^2]
# The override of an in-process SolverServer that a test reaches with plain sockets (CURVE is on by default; the
# tests of authentication are tests/test_curve.py and tests/test_auth.py)
PLAIN = 'server.auth="none"'


@pytest.fixture(scope="session", autouse=True)
def session_key_store(tmp_path_factory) -> str:
    """Every test, and every process a test starts (they inherit the environment), uses a fresh key store of this
    session (shared.keystore, $SIMPPI_KEYS): CURVE, on by default, works on a fresh machine, and no test reads or
    writes the user's own ~/.config/simppi/keys. Its key pairs are made here, as on a host that has run each
    process once: a test file run alone does not race a goal client against the robot making its pair (the first-use
    path has tests of its own, each on a store of its own)."""
    path = str(tmp_path_factory.mktemp("simppi_keys") / "keys")
    os.environ[KEYS_ENV] = path
    store = KeyStore(path)
    for role in ("solver", "robot", "goal_client"):
        store.pair(role)
    return path


@pytest.fixture(scope="session")
def model() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="session")
def chain(model):
    return model.kinematic_chain()


def warp_devices() -> list:
    """CPU always; every CUDA device present (the same kernels run on both). Without one, "cuda:0" is still listed
    and skips, so that the CUDA variants of each test exist (``pytest -k cuda``) and say why they did not run."""
    import warp as wp

    import solver_side  # noqa: F401  (quiet warp)

    wp.init()
    n_cuda = wp.get_cuda_device_count()
    if n_cuda == 0:
        return ["cpu", pytest.param("cuda:0", marks=pytest.mark.skip(reason="no CUDA device on this machine"))]
    return ["cpu"] + [f"cuda:{i}" for i in range(n_cuda)]


def present_warp_devices() -> list[str]:
    """The Warp devices on this machine (for a test that loops over them itself)."""
    return [d for d in warp_devices() if isinstance(d, str)]


PRECISIONS = ["float64", "float32"]  # mppi.precision values the kernel tests build and check


@pytest.fixture
def rng(request) -> np.random.Generator:
    """A fresh generator per test; the seed is printed so a failure can be replayed (SIMPPI_TEST_SEED)."""
    seed = int(os.environ.get("SIMPPI_TEST_SEED", np.random.SeedSequence().entropy % 2**32))
    print(f"{request.node.name}: SIMPPI_TEST_SEED={seed}")
    return np.random.default_rng(seed)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def planner_guide(planner) -> np.ndarray | None:
    """The goal-time target q* the planner solved for its last goal (mppi.goal_ik, on by default), which the
    NumPy twin takes as given (reference.solve's ``guide``); None when goal_ik is off."""
    target = planner.goal_target()
    return None if target is None else target.q


def run_python_ok(code: str, timeout_s: float = 900) -> None:
    """Run ``code`` in a fresh Python (the repository on its path; for what changes how the kernels compile, e.g.
    Warp's CPU blocks) and check that it exits 0 and prints "ok" last."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
                          timeout=timeout_s)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().endswith("ok")

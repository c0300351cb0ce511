"""Shared fixtures: the robot model, the Warp devices to test on, fresh random generators, and a key store of the
session's own."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

from shared.keystore import KEYS_ENV, KeyStore
from shared.arms.fr3 import FR3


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
def model() -> FR3:
    return FR3()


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


PRECISIONS = ["float64", "float32"]  # mppi.kernels.precision values the kernel tests build and check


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
    """The goal-time target q* the planner solved for its last goal (mppi.goal_ik.mode, on by default), which the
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


# Markers (pyproject.toml lists them): ``slow`` for the tests that took 10 s or more in a full run on the 2-core dev
# machine (``pytest --durations=0``, busy with other work: about 2-4 x their time alone), ``e2e`` for the modules whose
# tests start real processes (solver, robot, scripts), ``cuda`` for the cases on a CUDA device (skipped without one).
# ``python -m pytest -q -m "not slow"`` is the development subset (README); CI runs everything.
SLOW_TESTS = frozenset({
    # simppi-arm on the xArm 7 (tiny settings): the module's fixture, 12-16 s alone, 45 s on a loaded machine;
    # the second-run test 20-46 s
    "test_arm_setup.py::test_every_step_runs_and_the_outputs_load_through_arm",
    "test_arm_setup.py::test_the_network_file_is_what_the_solver_loads",
    "test_arm_setup.py::test_the_numpy_trainer_clears_the_bar_on_exact_labels_and_an_untrained_network_does_not",
    "test_arm_setup.py::test_the_spheres_cover_every_mesh_vertex_where_pinocchio_places_it",
    "test_arm_setup.py::test_a_second_run_skips_every_step_and_force_redoes_them",
    "test_auth.py::test_attackers_after_a_solver_restart",
    "test_auth.py::test_attackers_while_the_robot_pauses",
    "test_bench_wire.py::test_bench_wire_prints_and_writes_every_row",
    "test_collision_cost.py::test_bench_solver_times_obstacle_counts",
    "test_cost_terms.py::test_every_slot_is_written_by_the_kernel_and_switched_by_its_section",
    "test_curve.py::test_curve_settings_are_validated_before_anything_moves",
    "test_curve.py::test_keygen_command_writes_usable_key_pairs",
    "test_curve.py::test_lockstep_loopback_over_curve",
    "test_e2e.py::test_a_terminal_gets_a_progress_line_a_pipe_and_quiet_do_not",
    "test_e2e.py::test_goal_file_sequence",
    "test_e2e.py::test_lockstep_converges_to_the_fig11_target_within_5_s",
    "test_e2e.py::test_lockstep_is_deterministic",
    "test_e2e.py::test_realtime_runs_and_accounts_for_every_tick",
    "test_e2e.py::test_the_solver_says_what_its_first_seconds_are_spent_on",
    "test_faults.py::test_a_restarted_robot_is_served_by_the_running_solver",
    "test_faults.py::test_injected_drops_and_delays_match_in_both_summaries",
    "test_faults.py::test_solver_killed_mid_motion_robot_brakes_within_5_ticks_rests_and_resumes_after_restart",
    "test_franka.py::test_loopback_through_the_adapter_converges",
    "test_full_disk.py::test_the_robot_on_a_full_disk_loses_only_what_did_not_fit",
    "test_full_disk.py::test_the_solver_serves_on_when_its_dump_fails_and_says_data_was_lost",
    "test_goal_ik.py::test_closed_loop_reaches_a_goal_the_others_do_not",
    "test_live_goals.py::test_goal_changed_mid_motion_is_in_effect_within_2_ticks",
    "test_reproduce.py::test_merge_goals_joins_seed_runs_and_refuses_mismatches",
    "test_reproduce.py::test_quick_writes_every_experiment",
    "test_scenario_files.py::test_a_scene_file_runs_by_its_path",
    "test_scenarios.py::test_scenario_fails_with_its_own_cost_term_off",
    "test_scenarios.py::test_scenario_passes_in_lockstep",
    "test_scenarios.py::test_the_comparison_run_is_reported",
    "test_scenarios_obstacles.py::test_obstacle_scenario_passes_and_fails_with_the_term_off",
    "test_scenarios_ur5.py::test_ur5_local_minimum_reaches_its_targets",
    "test_scenarios_ur5.py::test_ur5_obstacle_scenario_passes_and_fails_with_the_term_off",
    "test_scenarios_ur5.py::test_ur5_self_collision_passes_and_fails_with_the_term_off",
    "test_ur5.py::test_loopback_reaches_a_6d_goal_on_the_ur5",
})
E2E_MODULES = frozenset({
    "test_auth", "test_bench", "test_bench_goals", "test_bench_wire", "test_config_cli", "test_curve", "test_e2e",
    "test_faults", "test_franka", "test_franky_sim", "test_full_disk", "test_fuzz", "test_hardening",
    "test_harness", "test_host", "test_hostile_solver", "test_live_goals", "test_netns", "test_obstacle_honesty",
    "test_recording", "test_recording_arm", "test_reproduce", "test_self_guard", "test_ur5",
    "test_view_obstacles", "test_world"})


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        module = item.path.stem
        if f"{item.path.name}::{item.originalname}" in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
        if module in E2E_MODULES:
            item.add_marker(pytest.mark.e2e)
        if "cuda" in item.name:
            item.add_marker(pytest.mark.cuda)

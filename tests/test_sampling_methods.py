"""The sampling methods as plug-ins (solver_side/methods): each declares its control steps, buffers and stages; the
planner builds its stage list once from them, and every stage launches exactly the kernels it declares (what
scripts/bench_solver.py groups the per-kernel timings by)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shared.config import SAMPLING_METHODS, load_config
from solver_side.methods import METHODS, TrajectoryMethod, sampling_method
from solver_side.planner import Planner
from tests.test_kernels import random_problem

CASES = {
    "single_instance": [],
    "single_instance_informed": ['mppi.informed.mode="on"', "mppi.informed.guide_w=0.5"],
    "single_instance_no_network": ["cost.self_collision.enabled=false"],
    "conventional": ['mppi.method="conventional"'],
    "spline": ['mppi.method="spline"', 'horizon.mode="fixed"'],
}


def planner_for(chain, case, fusion):
    cfg = load_config(overrides=[*CASES[case], f'mppi.kernels.fusion="{fusion}"', "mppi.samples=16",
                                 'mppi.kernels.graph="off"', 'mppi.kernels.precision="float64"'])
    return Planner(cfg, chain, "cpu")


class LaunchRecorder:
    """Records the name of every kernel launched through wp.launch and wp.launch_tiled while installed."""

    def __init__(self, monkeypatch):
        self.names: list[str] = []
        for attr in ("launch", "launch_tiled"):
            original = getattr(wp, attr)
            monkeypatch.setattr(wp, attr, self._wrap(original))

    def _wrap(self, original):
        def launch(kernel, *args, **kwargs):
            self.names.append(kernel.key)
            return original(kernel, *args, **kwargs)
        return launch

    def take(self) -> list[str]:
        names, self.names = self.names, []
        return names


def test_every_configurable_method_is_a_plugin():
    """Each mppi.method has its module's method, named after it; an unknown name is refused, naming the valid."""
    for name in SAMPLING_METHODS:
        assert sampling_method(name).name == name
    with pytest.raises(KeyError, match="expected one of"):
        sampling_method("cem")


@pytest.mark.parametrize("method", SAMPLING_METHODS)
def test_method_declares_control_steps_buffers_and_warm_start(method, chain):
    """The planner sizes M and its buffers from the method: M = control_steps * dof (as mppi.control_steps says),
    (N, K, dof) trajectories only for the methods that write them, and u* in place unless the warm start shifts."""
    cfg = load_config(overrides=[f'mppi.method="{method}"', "mppi.samples=16"])
    planner = Planner(cfg, chain, "cpu")
    m = planner.sampling_method
    assert m is METHODS[method]
    assert m.control_steps(cfg.mppi) == cfg.mppi.control_steps
    assert planner.control_len == m.control_steps(cfg.mppi) * chain.dof
    trajectories = isinstance(m, TrajectoryMethod)
    assert (planner.buffers.theta is not None) == trajectories == bool(m.buffers(16, cfg.mppi.steps, chain.dof))
    if trajectories:
        assert planner.buffers.theta.shape == planner.buffers.dtheta.shape == (16, cfg.mppi.steps, chain.dof)
    assert planner.buffers.update_params.in_place == int(not m.shift_warm_start)
    assert m.shift_warm_start == (method == "conventional")


@pytest.mark.parametrize("fusion", ["off", "on", "full"])
@pytest.mark.parametrize("case", list(CASES))
def test_stages_are_built_once_and_launch_what_they_declare(case, fusion, chain, rng, monkeypatch):
    """The stage list is the planner's, built at construction (the same stages, the same callables, before and
    after solves); a solve launches the declared kernels of its stages in order, each stage exactly its own; the
    trajectory stage (the benchmark's) likewise."""
    planner = planner_for(chain, case, fusion)
    before = planner.stages()
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    planner.solve(q, dq, goal_pos, goal_rot)
    after = planner.stages()
    assert [s.name for s in after] == [s.name for s in before]
    assert all(a.issue is b.issue for a, b in zip(after, before, strict=True))
    recorder = LaunchRecorder(monkeypatch)
    planner.solve(q, dq, goal_pos, goal_rot)
    assert recorder.take() == [k for s in after for k in s.kernels]
    planner.set_state(q, dq, goal_pos, goal_rot)
    for stage in after:
        stage.issue()
        assert recorder.take() == list(stage.kernels), stage.name
    alone = planner.trajectory_stage()
    alone.issue()
    assert recorder.take() == list(alone.kernels)
    has_state_update = isinstance(planner.sampling_method, TrajectoryMethod)
    assert ("state update" in [s.name for s in after]) == has_state_update
    assert alone.name == ("state update" if has_state_update else "state update (eq. 16 alone)")


def test_stage_list_is_not_rebuilt_per_solve(chain, rng, monkeypatch):
    """A solve issues the stored stages: the methods' stage builders are not called again after construction."""
    planner = planner_for(chain, "conventional", "on")
    calls = []
    for name in ("state_update", "cost"):
        original = getattr(type(planner.sampling_method), name)
        monkeypatch.setattr(type(planner.sampling_method), name,
                            lambda self, p, _o=original, _n=name: calls.append(_n) or _o(self, p))
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    for _ in range(3):
        r = planner.solve(q, dq, goal_pos, goal_rot)
    assert calls == [] and np.isfinite(r.ddq).all()

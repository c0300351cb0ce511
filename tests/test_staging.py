"""solver_side.staging: the state and the world in one buffer, one copy in (issue 28 item 3)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shared.config import load_config
from shared.world import W_MAX
from solver_side.planner import Planner
from solver_side.staging import WorldDevice
from solver_side.staging import ALIGN, Staging
from tests.conftest import warp_devices
from tests.test_kernels import random_problem

FIELDS = {"a": (wp.float64, (7,)), "n": (wp.int32, (1,)), "v": (wp.vec3f, (5,)), "q": (wp.vec4d, (3,))}


def test_fields_are_aligned_disjoint_and_inside_the_buffer():
    """Every field starts at a multiple of ALIGN, after the end of the one before; the buffer holds the last."""
    s = Staging(FIELDS, "cpu", separate=True)
    ends = 0
    for name, (dtype, shape) in FIELDS.items():
        off = s.offsets[name]
        assert off % ALIGN == 0 and off >= ends
        ends = off + int(np.prod(shape)) * wp.types.type_size_in_bytes(dtype)
        assert s.device[name].ptr == s.device_buffer.ptr + off and s.host[name].ptr == s.host_buffer.ptr + off
    assert ends <= s.size == s.device_buffer.shape[0] == s.host_buffer.shape[0]


@pytest.mark.parametrize("device", warp_devices())
def test_what_the_host_writes_arrives_whole_in_one_copy(device, rng):
    """Random values written into every host view reach the device views, field for field, after one copy_in;
    before it the device holds zeros (the twins are separate memory)."""
    s = Staging(FIELDS, device, separate=True, pinned=device != "cpu")
    want = {}
    for name, view in s.host.items():
        v = view.numpy()
        v[...] = (rng.integers(-9, 9, v.shape) if v.dtype.kind == "i" else rng.standard_normal(v.shape))
        want[name] = v.copy()
    assert all(not np.any(s.device[n].numpy()) for n in FIELDS)
    s.copy_in()
    wp.synchronize_device(device)
    for name, v in want.items():
        np.testing.assert_array_equal(s.device[name].numpy(), v, err_msg=name)


def test_without_a_twin_the_host_views_are_the_devices_and_only_the_cpu_may_do_that():
    s = Staging(FIELDS, "cpu", separate=False)
    assert all(s.host[n] is s.device[n] for n in FIELDS) and s.host_buffer is s.device_buffer
    s.copy_in()  # nothing to copy
    with pytest.raises(ValueError, match="lives on the CPU"):
        Staging(FIELDS, "cuda:0", separate=False)


class CopyCounter:
    def __init__(self, monkeypatch) -> None:
        self.calls = 0
        real = wp.copy

        def counting(*args, **kwargs):
            self.calls += 1
            return real(*args, **kwargs)

        monkeypatch.setattr(wp, "copy", counting)


@pytest.mark.parametrize("device", warp_devices())
def test_a_planner_copies_state_and_world_in_with_one_copy(device, chain, rng, monkeypatch):
    """With fusion off (and on CUDA with it on), the solve's "copy in" stage is one wp.copy, whatever the world
    holds; the world's device arrays are views of the staging buffer; set_state and set_world reach the kernels
    (the state the device holds after the copy is the one staged, the world's count and first row too)."""
    fusions = ["off"] if device == "cpu" else ["off", "on"]
    for fusion in fusions:
        p = Planner(load_config(overrides=[f'mppi.kernels.fusion="{fusion}"', 'mppi.kernels.graph="off"']), chain,
                    device)
        assert all(a.ptr >= p.buffers.staging.device_buffer.ptr for a in p.world_device)
        assert isinstance(p.world_device, WorldDevice) and p.world_device.kind.shape == (W_MAX,)
        q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
        p.set_state(q, dq, goal_pos, goal_rot)
        row = np.zeros(15)
        row[:2] = (7, 0)  # id 7, a sphere
        row[2:5] = (0.5, -0.2, 0.3)
        row[5] = 1.0  # quaternion w
        row[9:12] = (0.05, 0.0, 0.0)
        p.set_world(row[None, :])
        copy_in = [s for s in p.stages() if s.name == "copy in"]
        assert len(copy_in) == 1
        counter = CopyCounter(monkeypatch)
        copy_in[0].issue()
        wp.synchronize_device(device)
        monkeypatch.undo()
        assert counter.calls == 1, fusion
        d = p.dof
        np.testing.assert_allclose(p.buffers.state.numpy()[:d], q, rtol=1e-6)
        assert p.world_device.count.numpy()[0] == 1
        np.testing.assert_allclose(p.world_device.position.numpy()[0], (0.5, -0.2, 0.3), rtol=1e-6)


def test_fused_on_the_cpu_has_no_copy_in_and_one_allocation(chain):
    p = Planner(load_config(overrides=['mppi.kernels.fusion="on"']), chain, "cpu")
    assert not p.buffers.staging.separate and "copy in" not in [s.name for s in p.stages()]

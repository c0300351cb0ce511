"""One buffer for what a solve reads from the host: the measured state and the world (issue 28 item 3).

The fields are laid out one after another, each at a 16-byte boundary, in one device allocation and (where the
kernels cannot read the host's memory in place) one host twin of the same layout, pinned on CUDA. Each field is a
typed Warp array that views its slice of either allocation; the views never move (a captured graph keeps their
addresses). The host side writes its views; the solve's "copy in" is then one copy of the whole buffer, where it
was one per array (the state and the world's six: seven small host-to-device copies per solve on CUDA).

On the CPU with fusion on, the kernels read the host's buffer itself: one allocation, no copy at all.

:func:`solve_staging` lays out a solve's buffer (the state, then the world's arrays: :class:`WorldDevice`);
:class:`StagedInputs` writes the planner's measured state, goal and world into its host views."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import warp as wp

from shared.world import ROW, W_MAX, WorldArrays
from solver_side.kernels.layout import goal_velocity_slice, state_size

ALIGN = 16  # bytes: every field starts at a multiple (vec4d needs 8, a CUDA transaction likes 16)


def _field_bytes(dtype: Any, shape: tuple[int, ...]) -> int:
    return int(np.prod(shape, dtype=np.int64)) * wp.types.type_size_in_bytes(dtype)


class Staging:
    """``fields``: name -> (Warp dtype, shape), in layout order. ``separate``: a host twin of its own (else the host
    views are the device's, which must then be the CPU). ``pinned``: the host twin in page-locked memory (CUDA).

    ``device[name]`` and ``host[name]`` are the typed views; :meth:`copy_in` copies the host twin to the device
    (nothing without one)."""

    def __init__(self, fields: dict[str, tuple[Any, tuple[int, ...]]], device: str, separate: bool,
                 pinned: bool = False) -> None:
        if not separate and device != "cpu":
            raise ValueError(f"a staging buffer without a host twin lives on the CPU, not on {device!r}")
        self.offsets: dict[str, int] = {}
        size = 0
        for name, (dtype, shape) in fields.items():
            self.offsets[name] = size
            size += -(-_field_bytes(dtype, shape) // ALIGN) * ALIGN
        self.size = size
        self.device_buffer = wp.zeros(size, dtype=wp.uint8, device=device)
        self.host_buffer = wp.zeros(size, dtype=wp.uint8, device="cpu", pinned=pinned) if separate else \
            self.device_buffer
        self.separate = separate
        self.device = self._views(self.device_buffer, fields, device, False)
        self.host = self._views(self.host_buffer, fields, "cpu", pinned) if separate else self.device

    def _views(self, buf: wp.array, fields, device: str, pinned: bool) -> dict[str, wp.array]:
        return {name: wp.array(ptr=buf.ptr + self.offsets[name], dtype=dtype, shape=shape, device=device,
                               pinned=pinned, capacity=_field_bytes(dtype, shape))
                for name, (dtype, shape) in fields.items()}

    def copy_in(self) -> None:
        """The host twin to the device: one copy (on CUDA asynchronous on the current stream; recordable in a
        graph)."""
        if self.separate:
            wp.copy(self.device_buffer, self.host_buffer)


class WorldDevice(NamedTuple):
    """The world on the planner's device, for the collision kernel (shared.world, "fixed-size arrays"): W_MAX rows
    each, rows >= count zero; scalar = the kernel set's (float32 or float64). Views of the solve's staging buffer,
    allocated once, never moved (a captured graph keeps their addresses): ``set_world`` writes the host's views,
    which the solve's "copy in" copies in with the state, one copy (on the CPU with fusion on the kernels read the
    host's views themselves).

    NB: ``quaternion`` is (w, x, y, z), the project's order, in a plain 4-vector: not a ``wp.quat`` (x, y, z, w)."""

    count: wp.array  # (1,) int32: active obstacles
    kind: wp.array  # (W_MAX,) int32: 0 sphere, 1 box, 2 capsule
    position: wp.array  # (W_MAX,) vec3 [m], base frame, at the state's time
    quaternion: wp.array  # (W_MAX,) vec4 (w, x, y, z)
    size: wp.array  # (W_MAX,) vec3 [m]: sphere (r, 0, 0), box (hx, hy, hz), capsule (r, half length, 0)
    velocity: wp.array  # (W_MAX,) vec3 [m/s]: position at horizon time t is p + v t


def solve_staging(ks, dof: int, device: str, separate: bool) -> Staging:
    """The staging buffer of one solve for kernel set ``ks``: the state (kernels/layout.py) and the world's arrays
    (:class:`WorldDevice`'s fields), pinned on CUDA; ``separate`` as :class:`Staging`'s."""
    scalar, vec3 = ks.dtypes.scalar, ks.dtypes.vec3
    vec4 = wp.vec4f if scalar == wp.float32 else wp.vec4d
    return Staging({"state": (scalar, (state_size(dof),)), "count": (wp.int32, (1,)), "kind": (wp.int32, (W_MAX,)),
                    "position": (vec3, (W_MAX,)), "quaternion": (vec4, (W_MAX,)), "size": (vec3, (W_MAX,)),
                    "velocity": (vec3, (W_MAX,))}, device, separate=separate, pinned=device != "cpu")


class StagedInputs:
    """What ``set_state`` and ``set_world`` write: numpy views of a :func:`solve_staging` buffer's host side (copied
    in by the solve's first stage, so a captured graph carries them; on the CPU with fusion on, the kernels' own),
    and the world on the host."""

    def __init__(self, staging: Staging, dof: int) -> None:
        self.dof = dof
        self.state_view = staging.host["state"].numpy()
        self.world_views = WorldDevice(*(staging.host[f].numpy() for f in WorldDevice._fields))
        self.world = WorldArrays.empty()  # the world of the last set_world, float64 on the host
        self._world_rows = np.zeros((0, ROW))  # what the arrays hold (to skip unchanged worlds)
        self.world_updates = 0  # set_world calls that changed the arrays

    def set_state(self, q, dq, goal_pos, goal_rot, goal_vel=None) -> bool:
        """The measured state and the goal into the state view (kernels/layout.py); whether the goal moves, as the
        kernels see it after the cast (layout.goal_moving)."""
        d = self.dof
        v = self.state_view  # of the kernels' scalar type: these assignments are the one conversion in
        v[:d] = q
        v[d:2 * d] = dq
        v[2 * d:2 * d + 3] = goal_pos
        v[2 * d + 3:2 * d + 12] = np.asarray(goal_rot).reshape(9)
        vel = goal_velocity_slice(d)
        v[vel] = 0.0 if goal_vel is None else goal_vel
        return bool(np.any(v[vel] != 0.0))

    def set_world(self, rows: np.ndarray, rev: int = 0) -> None:
        """Packed rows (n <= W_MAX, 15), already validated, into :attr:`world` and the world views; nothing is
        written when the rows did not change (the revision is kept)."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.shape == self._world_rows.shape and np.array_equal(rows, self._world_rows):
            self.world = self.world._replace(rev=int(rev))
            return
        self.world = w = self.world.filled(rows, rev)
        v = self.world_views  # of the kernels' scalar type: these assignments convert
        v.count[0] = w.count
        v.kind[:] = w.kind
        v.position[:] = w.position
        v.quaternion[:] = w.quaternion
        v.size[:] = w.size
        v.velocity[:] = w.velocity
        self._world_rows = rows.copy()
        self.world_updates += 1

"""One buffer for what a solve reads from the host: the measured state and the world (issue 28 item 3).

The fields are laid out one after another, each at a 16-byte boundary, in one device allocation and (where the
kernels cannot read the host's memory in place) one host twin of the same layout, pinned on CUDA. Each field is a
typed Warp array that views its slice of either allocation; the views never move (a captured graph keeps their
addresses). The host side writes its views; the solve's "copy in" is then one copy of the whole buffer, where it
was one per array (the state and the world's six: seven small host-to-device copies per solve on CUDA).

On the CPU with fusion on, the kernels read the host's buffer itself: one allocation, no copy at all."""

from __future__ import annotations

from typing import Any

import numpy as np
import warp as wp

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

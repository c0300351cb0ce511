"""The solver's device and precision, resolved once at setup (server.device, mppi.kernels.precision)."""

from __future__ import annotations

import warp as wp

from shared.errors import ConfigError


def resolve_device(name: str) -> str:
    """'auto' -> 'cuda:0' when a CUDA device exists, else 'cpu'; 'cuda' -> 'cuda:0'; others checked to exist."""
    wp.init()
    n_cuda = wp.get_cuda_device_count()
    if name == "auto":
        return "cuda:0" if n_cuda > 0 else "cpu"
    if name == "cuda":
        name = "cuda:0"
    if name == "cpu":
        return name
    index = int(name.split(":")[1])
    if index >= n_cuda:
        raise ConfigError("server.device", name, f"'cpu' or one of cuda:0..cuda:{n_cuda - 1}" if n_cuda
                          else "'cpu' or 'auto' (no CUDA device is present)")
    return name


def resolve_precision(name: str, device: str) -> str:
    """mppi.kernels.precision for a resolved device: 'auto' -> float32 on CUDA, float64 on the CPU
    (docs/configuration.md, says why); 'float32' and 'float64' as given."""
    if name == "auto":
        return "float64" if device == "cpu" else "float32"
    return name

"""The sampling methods as plug-ins, one module each (as MuJoCo MPC's planners share one interface): each declares
its control steps and its buffers and builds its own stages on the solve's buffers (:class:`SamplingMethod`,
solver_side/buffers.SolveBuffers); solver_side/stages.py puts them into the stage list once (``Planner.stages``)."""

from __future__ import annotations

from shared.config import SAMPLING_METHODS

from .base import SamplingMethod, Stage, TrajectoryMethod
from .conventional import Conventional
from .single_instance import SingleInstance
from .spline import Spline

# mppi.method's names are the config's (shared.config.SAMPLING_METHODS); each has its plug-in, by the plug-in's name
_PLUGINS = {m.name: m for m in (SingleInstance(), Conventional(), Spline())}
METHODS: dict[str, SamplingMethod] = {name: _PLUGINS[name] for name in SAMPLING_METHODS}


def sampling_method(name: str) -> SamplingMethod:
    """The method of ``mppi.method = name``; KeyError naming the valid ones otherwise."""
    if name not in METHODS:
        raise KeyError(f"mppi.method {name!r}: expected one of {list(METHODS)}")
    return METHODS[name]


__all__ = ["METHODS", "Conventional", "SamplingMethod", "SingleInstance", "Spline", "Stage", "TrajectoryMethod",
           "sampling_method"]

"""Warp kernels of the single-instance MPPI solve; the same kernels run on ``cpu`` and ``cuda``, built for float32
or float64 from the same source (``mppi.kernels.precision``).

Every kernel module is written against the types of :mod:`solver_side.kernels.dtypes` (``scalar``, ``vec3``,
``mat33``, and the vectors and structs built from them; never ``wp.float64``, ``wp.vec3d`` and the like, which
tests/test_kernels.py checks) and imports its siblings relatively. This package is the
float64 set; :func:`kernel_set` returns either set, building the float32 one on first use by importing the same
files under the package name ``solver_side.kernels_float32`` (so Warp compiles it as separate modules).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from types import ModuleType, SimpleNamespace

PRECISION = "float64"  # of this package; read by .dtypes
PRECISIONS = ("float32", "float64")
MODULES = ("dtypes", "layout", "robots", "kinematics", "costs", "horizon", "manipulability", "self_collision",
           "self_distance", "collision", "sampling", "rollout", "collision_stage", "update", "informed", "goal_ik",
           "stop_bound")


def kernel_set(precision: str) -> SimpleNamespace:
    """The kernel modules built for ``precision`` ("float32" or "float64"), as attributes named after the modules
    (``ks.rollout.rollout_kernel``, ``ks.dtypes.scalar``). Built once per process and precision."""
    if precision not in PRECISIONS:
        raise ValueError(f"kernel precision {precision!r}: expected one of {PRECISIONS}")
    name = __name__ if precision == PRECISION else f"{__name__}_{precision}"
    if name not in sys.modules:
        package = ModuleType(name, f"The {precision} build of {__name__} (see {__name__}.kernel_set).")
        package.__path__ = list(__path__)  # the same files
        package.__spec__ = importlib.util.spec_from_loader(name, None, is_package=True)
        package.__spec__.submodule_search_locations = package.__path__
        package.PRECISION = precision
        sys.modules[name] = package
    return SimpleNamespace(precision=precision, package=name,
                           **{m: importlib.import_module(f"{name}.{m}") for m in MODULES})

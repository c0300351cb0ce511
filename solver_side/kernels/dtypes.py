"""The precision of one kernel set: the scalar and the fixed-size vector and matrix types every kernel module of
``solver_side.kernels`` is written against.

Which precision is read from the package that imports this module (its ``PRECISION``): ``solver_side.kernels``
itself is the float64 set; :func:`solver_side.kernels.kernel_set` builds the float32 set from the same files
under another package name, so Warp compiles each set as its own modules and a planner picks one at setup.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp


PRECISION: str = getattr(sys.modules[__package__], "PRECISION", "float64")
if PRECISION == "float32":
    scalar = wp.float32
    vec3 = wp.vec3f
    vec4 = wp.vec4f
    mat33 = wp.mat33f
    np_scalar = np.float32
elif PRECISION == "float64":
    scalar = wp.float64
    vec3 = wp.vec3d
    vec4 = wp.vec4d
    mat33 = wp.mat33d
    np_scalar = np.float64
else:  # kernel_set validates first; this guards a package set up by hand
    raise ValueError(f"kernel precision {PRECISION!r}: expected 'float32' or 'float64'")

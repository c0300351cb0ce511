"""The solver side: single-instance MPPI (paper Algorithm 2) in NVIDIA Warp, served over ZeroMQ."""

import warp as _wp

_wp.config.log_level = _wp.LOG_WARNING  # no greeting or per-module load lines on every start

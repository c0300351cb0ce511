"""Warp kernels of the single-instance MPPI solve (float64; the same kernels run on ``cpu`` and ``cuda``)."""

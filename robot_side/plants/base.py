"""The interface between the robot loop and whatever moves: read the state, write a torque, one tick each."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np


class PlantState(NamedTuple):
    q: np.ndarray  # [rad]
    dq: np.ndarray  # [rad/s]
    t_s: float  # plant time [s]


class Plant(Protocol):
    """One control tick = ``read()`` then ``apply(tau)``; a simulated plant advances one period in ``apply``."""

    dof: int

    def reset(self, q0: np.ndarray) -> None:
        """Start at rest in ``q0``."""

    def read(self) -> PlantState:
        """The measured state (copies)."""

    def apply(self, tau_nm: np.ndarray) -> None:
        """Command joint torques [Nm] for one period (gravity included: the plant adds none)."""

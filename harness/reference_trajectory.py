"""A pose reference trajectory for tracking (the paper's Fig. 10): cubic in time from a start to an end pose.

p(t) = p0 + (p1 - p0) s(t) and R(t) = R0 exp(s(t) log(R0^T R1)) with the cubic time scaling s = 3 tau^2 - 2 tau^3,
tau = t / T clipped to [0, 1]: zero velocity at both ends, the rotation along the geodesic. After T the reference
rests at the end pose. Its velocity (:meth:`CubicPoseReference.velocity`) is what a streamed reference sends with
each point (the state's goal_vel): dp/dt = (p1 - p0) ds/dt and the angular velocity R0 log(R0^T R1) ds/dt in the
base frame (the body-frame rate log(R0^T R1) ds/dt commutes with exp(s log(...)), so R0 maps it as R(t) would).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from shared.errors import ConfigError


@dataclass(frozen=True)
class CubicPoseReference:
    """The reference from (start_pos [m], start_rot) to (end_pos, end_rot) over ``duration_s`` [s]."""

    start_pos: np.ndarray
    start_rot: np.ndarray
    end_pos: np.ndarray
    end_rot: np.ndarray
    duration_s: float

    def __post_init__(self) -> None:
        if not (isinstance(self.duration_s, (int, float)) and self.duration_s > 0):
            raise ConfigError("reference.duration_s", self.duration_s, "a duration > 0 [s]")
        object.__setattr__(self, "_log", pin.log3(np.asarray(self.start_rot).T @ np.asarray(self.end_rot)))

    def scaling(self, t_s: float) -> float:
        """s(t) = 3 tau^2 - 2 tau^3, tau = t / T in [0, 1]."""
        tau = min(1.0, max(0.0, t_s / self.duration_s))
        return tau * tau * (3.0 - 2.0 * tau)

    def rate(self, t_s: float) -> float:
        """ds/dt = 6 tau (1 - tau) / T inside [0, T], 0 outside."""
        tau = t_s / self.duration_s
        if not 0.0 < tau < 1.0:
            return 0.0
        return 6.0 * tau * (1.0 - tau) / self.duration_s

    def velocity(self, t_s: float) -> np.ndarray:
        """(linear [m/s], angular [rad/s]) of the reference at ``t_s``, base frame, as one 6-vector."""
        ds = self.rate(t_s)
        lin = ds * (np.asarray(self.end_pos) - np.asarray(self.start_pos))
        ang = ds * (np.asarray(self.start_rot) @ self._log)
        return np.concatenate([lin, ang])

    def __call__(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of the reference at time ``t_s``."""
        s = self.scaling(t_s)
        pos = np.asarray(self.start_pos) + s * (np.asarray(self.end_pos) - np.asarray(self.start_pos))
        return pos, np.asarray(self.start_rot) @ pin.exp3(s * self._log)

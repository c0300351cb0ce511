"""Eq. 25's noiseless rest point on the 2-DoF planar arm (Table II): where the weighted mean of the samples would hold
the arm at rest without sampling noise, in NumPy, for the table's 'rest offset' column and
scripts/diagnose_table2.py.
"""

from __future__ import annotations

import numpy as np

from shared.arms.planar import TABLE2_GOAL


def goal_q() -> np.ndarray:
    """The elbow-up (q2 > 0, as the start) joint angles of TABLE2_GOAL, closed form."""
    from shared.arms.planar import LINK_LENGTHS_M

    l1, l2 = LINK_LENGTHS_M
    x, y = TABLE2_GOAL[0], TABLE2_GOAL[1]
    q2 = float(np.arccos((x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)))
    q1 = float(np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2)))
    return np.array([q1, q2])


def eq25_mean_at_rest(cfg, q: np.ndarray, sigma: float, grid: int = 201) -> np.ndarray:
    """E[u*] of eq. 25 without sampling noise, in NumPy: the arm at rest at ``q``, warm start 0, so u* is the mean
    of the constant accelerations x under the prior N(0, sigma^2 I) weighted by exp(-S(x) / lambda), S the eq. 41-42
    cost of the prediction (eq. 16 from rest: q + x t_k^2 / 2, t_k = (k + 1) dt1, closed-form FK), integrated on a
    grid of +-6 prior (or weight) widths. With a linear map from x to the tip the weights are Gaussian about the
    minimiser and the mean is the minimiser; the curvature of the forward kinematics skews them, and the mean is
    not where S is smallest."""
    from shared.arms.planar import forward_kinematics_xy

    m, c = cfg.mppi, cfg.cost.tracking
    t = m.dt1_s * np.arange(1, m.steps + 1)
    half = 6.0 * min(sigma, 0.8)
    ax = np.linspace(-half, half, grid)
    x = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1)
    d = forward_kinematics_xy(q + 0.5 * x[..., None, :] * t[:, None] ** 2)[..., :2] - np.asarray(TABLE2_GOAL)[:2]
    e2 = (d ** 2).sum(-1)
    log_w = -(c.w_pos * e2.sum(-1) + c.w_terminal * e2[..., -1]) / m.temperature - 0.5 * (x ** 2).sum(-1) / sigma ** 2
    w = np.exp(log_w - log_w.max())
    return (w[..., None] * x).sum((0, 1)) / w.sum()


def rest_equilibrium(cfg, sigma: float, iterations: int = 4) -> np.ndarray:
    """The rest state at which eq25_mean_at_rest is zero (Newton from the goal's joint angles): where a noiseless
    eq. 25 would hold the arm. Returns the tip's offset from the goal (x, y) [m]."""
    from shared.arms.planar import forward_kinematics_xy

    q = goal_q()
    for _ in range(iterations):
        m = eq25_mean_at_rest(cfg, q, sigma)
        h = 1e-6
        jac = np.stack([(eq25_mean_at_rest(cfg, q + h * e, sigma) - m) / h for e in np.eye(2)], axis=1)
        q = q - np.linalg.solve(jac, m)
    return forward_kinematics_xy(q)[:2] - np.asarray(TABLE2_GOAL)[:2]

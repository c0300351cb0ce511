"""How big each experiment runs (full and --quick) and the settings several share (the Fig. 11 goal, the
STORM-like configurations).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from shared.config import STORM_LIKE
from shared.geometry import rotation_from_quat_wxyz
from shared.goals import FIG11_POSITION, FIG11_QUATERNION


DOWN_ROT = rotation_from_quat_wxyz(FIG11_QUATERNION)


FIG11_GOAL = np.asarray(FIG11_POSITION)


FIG11_DEADLINE_S = 2.0  # issue 12's Fig. 11 target: e_cur < 1e-3 within this


# shared/presets/storm_like.toml: Algorithm 1, N = 500, K = 30 of 0.02 s, eq. 43
STORM_DEFAULT = list(STORM_LIKE)


STORM_OURS = [*STORM_LIKE, "mppi.samples=128", "mppi.steps=64", "mppi.coarse_steps=64"]  # at the paper's N and K


# Fig. 15: STORM's sizes with the paper's own tracking cost eq. 28 (the preset without its cost.tracking.form)
STORM_EQ28 = [s for s in STORM_LIKE if not s.startswith("cost.tracking.form=")]


class Sizes(NamedTuple):
    """How big one experiment runs: samples and steps overrides (FR3 / planar) and durations [s]."""

    overrides: tuple[str, ...]  # applied to every FR3 run ("" = the paper's N = 128, K = 64)
    duration_s: float
    extra: dict


FULL = {
    "table2": Sizes((), 17.0, {"samples": 5000, "steps": 50}),
    "fig9": Sizes((), 6.0, {}),
    "fig10": Sizes((), 0.0, {"durations": (2.0, 3.0, 6.0), "hold_s": 1.0, "discounts": (0.85, 0.99),
                             "static_goal": (2.0,)}),
    "fig11": Sizes((), 10.0, {}),
    "fig13": Sizes((), 6.0, {}),
    "table3": Sizes((), 10.0, {"storm_default": STORM_DEFAULT, "storm_ours": STORM_OURS}),
    "fig15": Sizes((), 45.0, {"every_s": 5.0, "storm": STORM_EQ28}),
    "goals": Sizes((), 5.0, {"goals": 50, "seeds": (0, 1, 2)}),  # duration_s: each goal's hold
}


_SMALL = ("mppi.samples=16", "mppi.steps=12", "mppi.coarse_steps=4")


QUICK = {
    "table2": Sizes((), 2.0, {"samples": 64, "steps": 10}),
    "fig9": Sizes(_SMALL, 0.3, {}),
    # (a 0.1 s reference from the ready pose moves the flange at 5.4 m/s, beyond the goal velocity the wire takes)
    "fig10": Sizes(_SMALL, 0.0, {"durations": (0.2, 0.3, 0.6), "hold_s": 0.05, "discounts": (0.85,),
                                 "static_goal": (0.2,)}),
    "fig11": Sizes(_SMALL, 0.3, {}),
    "fig13": Sizes(_SMALL, 0.15, {}),
    "table3": Sizes((), 0.3, {"storm_default": [*STORM_DEFAULT, "mppi.samples=16", "mppi.steps=6",
                                                "mppi.coarse_steps=6"],
                               "storm_ours": [*STORM_OURS, "mppi.samples=16", "mppi.steps=8", "mppi.coarse_steps=8"],
                               "ours": list(_SMALL)}),
    "fig15": Sizes(_SMALL, 0.9, {"every_s": 0.1, "storm": [*STORM_EQ28, "mppi.samples=16", "mppi.steps=6",
                                                          "mppi.coarse_steps=6"]}),
    "goals": Sizes(_SMALL, 1.0, {"goals": 2, "seeds": (0,)}),
}


TITLES: dict[str, str] = {  # each experiment's section title, in the page's order
    "table2": "Table II: sampling methods on a 2-DoF planar arm",
    "fig10": "Fig. 10: trajectory tracking",
    "fig9": "Fig. 9: single-instance vs spline sampling at a fixed horizon",
    "fig11": "Fig. 11: fixed vs dynamic dt2",
    "fig13": "Fig. 13: the dynamic horizon's eB1 and eB2",
    "table3": "Table III: against STORM-like configurations (cost eq. 43)",
    "fig15": "Fig. 15: nine targets, four infeasible, switched every 5 s",
    "goals": "Random reachable 6-D goals, both arms",
}

"""The solver's cost terms, declared once: name, slot, equation and config section of each.

Every per-term array of the solve (the kernels' ``terms`` (N, K, T) and ``term_totals`` (N, T), the NumPy twin's
``term_costs``, ``Planner.term_breakdown`` and the solver's ``--dump``) has one slot per row of :data:`COST_TERMS`,
in its order. The Warp kernels take their slot constants from this table (``solver_side/kernels/costs.py``), the
NumPy twin orders its terms by it (:func:`in_order`), and ``tests/test_cost_terms.py`` checks that the kernels, the
twin and the configuration agree with it. Adding a term is a row here, its Warp code (a ``TERM_<NAME>`` constant in
``costs.py`` and the slot written in ``rollout.py``) and its NumPy twin (``reference.solve``); a row without a
kernel constant stops the kernels' import, a row without a twin stops ``reference.solve`` (docs/cost_terms.md).
"""

from __future__ import annotations

from typing import NamedTuple


class CostTerm(NamedTuple):
    name: str  # the key in every per-term output
    index: int  # the slot in every per-term array
    equation: str  # where the paper defines it ("not in the paper" for simppi's own terms)
    section: str  # the config section it reads (a dotted path into shared.config.Config)


COST_TERMS: tuple[CostTerm, ...] = (
    CostTerm("tracking", 0, "eq. 28 (or eq. 43, or eq. 41-42 by cost.tracking.form)", "cost.tracking"),
    CostTerm("damping", 1, "eq. 29", "cost.damping"),
    CostTerm("limit_pos", 2, "eq. 32", "cost.limits"),
    CostTerm("limit_vel", 3, "eq. 33", "cost.limits"),
    CostTerm("self_collision", 4, "eq. 34", "cost.self_collision"),
    CostTerm("manipulability", 5, "eq. 35", "cost.manipulability"),
    CostTerm("centering", 6, "eq. 36-37", "cost.centering"),
    # the joint-space pull toward the informed IK target or the goal-time q* (mppi.informed.guide_w, guide_fade)
    CostTerm("guide", 7, "not in the paper", "mppi.informed"),
    CostTerm("collision", 8, "not in the paper (obstacles, docs/collision.md)", "cost.collision"),
    # the robot's self-distance brake kept a last resort: the clearance at the predicted rest (docs/cost_terms.md)
    CostTerm("self_distance", 9, "not in the paper (the robot's self-distance brake, docs/safety.md)",
             "cost.self_distance"),
)


def check_table(table: tuple[CostTerm, ...]) -> None:
    """Raise ValueError unless the rows' indices are 0, 1, ... in order and their names unique identifiers."""
    for position, term in enumerate(table):
        if term.index != position:
            raise ValueError(f"cost term {term.name!r}: index {term.index}, but it is row {position} of the table "
                             f"(the indices must be 0..{len(table) - 1} in order)")
        if not term.name.isidentifier() or term.name != term.name.lower():
            raise ValueError(f"cost term {term.name!r}: the name must be a lower-case identifier")
    names = [t.name for t in table]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"cost terms {duplicates}: each name must appear once")


check_table(COST_TERMS)
TERM_NAMES: tuple[str, ...] = tuple(t.name for t in COST_TERMS)
N_TERMS = len(COST_TERMS)


def term_index(name: str) -> int:
    """The slot of the term called ``name``; KeyError naming the valid terms otherwise."""
    for term in COST_TERMS:
        if term.name == name:
            return term.index
    raise KeyError(f"no cost term {name!r}: expected one of {[t.name for t in COST_TERMS]}")


def in_order(parts: dict) -> list:
    """``parts`` (one value per term name) as a list in the table's slot order. ValueError naming the terms that
    have no value, or the values that have no row: a term added to the table needs its NumPy twin."""
    names = [t.name for t in COST_TERMS]
    missing = [n for n in names if n not in parts]
    extra = sorted(set(parts) - set(names))
    if missing or extra:
        raise ValueError(f"cost terms: the table (shared/cost_terms.py) has {names}; no value given for {missing}"
                         f"{f', and no row for {extra}' if extra else ''}")
    return [parts[n] for n in names]

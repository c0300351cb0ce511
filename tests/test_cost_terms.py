"""The table of cost terms (shared/cost_terms.py) against everything that has one slot per term: the kernels'
constants (both precisions), the NumPy twin's order, the planner's per-term accounting and the config sections;
and a row added without its kernel or its twin fails loudly."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shared import cost_terms
from shared.config import Config, CostConfig, load_config
from solver_side import reference as ref
from solver_side.kernels import PRECISIONS, kernel_set
from solver_side.arm_inputs import arm_spheres
from solver_side.planner import Planner
from tests.test_collision_cost import world_near_arm
from shared.self_collision import SelfCollisionNet
from tests.conftest import planner_guide
from tests.test_fusion import colliding_configurations
from tests.test_kernels import random_problem

ROOT = Path(__file__).resolve().parents[1]
# every term non-zero: damping at any e_cur (b3 above any eq. 26 error), the informed guide on, obstacles by the arm
# goal_ik off: its q* is scored with the self-collision network, so switching cost.self_collision off would move
# q*, and with it the guide and the informed samples (by design); the guide then pulls to the per-solve IK target
EVERY_TERM = ["cost.damping.b3=100.0", 'mppi.informed.mode="on"', "mppi.informed.guide_w=0.5", "mppi.samples=32",
              'mppi.kernels.precision="float64"', 'mppi.goal_ik.mode="off"', "cost.self_distance.enabled=true"]
NET = SelfCollisionNet.load()
EXTRA = cost_terms.CostTerm("friction", cost_terms.N_TERMS, "not in the paper", "cost.damping")


def section(cfg: Config, path: str):
    obj = cfg
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def switch_off(term: cost_terms.CostTerm) -> str:
    """The override that turns the term off: its section's ``enabled``, or the guide's weight (mppi.informed has no
    switch of its own for it)."""
    return f"{term.section}.enabled=false" if term.section.startswith("cost.") else "mppi.informed.guide_w=0.0"


def solve_every_term(chain, rng, overrides):
    """One float64 CPU solve with every term exercised, and the reference on the same samples."""
    planner = Planner(load_config(overrides=[*EVERY_TERM, *overrides]), chain, "cpu")
    _, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
    # so that eq. 34 acts, whatever the horizon, and the self-distance term too (the robot's spheres inside its
    # margin at the rest of the measured state: the network's colliding set also holds pairs the guard leaves out)
    cfg = load_config(overrides=EVERY_TERM)
    candidates = colliding_configurations(NET, chain, rng, 64)
    near = ref.self_distance_cost(chain, ref.self_distance_spheres(cfg), candidates, np.tile(dq, (64, 1)), cfg)
    q = candidates[int(np.argmax(near > 0.0))]
    planner.set_world(world_near_arm(chain, arm_spheres(Config()), q, rng, 4), rev=1)  # (also with the term off)
    planner.set_warm_start(u)
    planner.solve(q, dq, goal_pos, goal_rot)
    du = planner.last_samples()
    expect = ref.solve(chain, planner.cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, world=planner.world,
                       spheres=planner.joint_spheres, guide=planner_guide(planner))
    return planner, expect


def test_table_is_ordered_and_unique():
    """Rows are numbered 0..T-1 in order with unique lower-case names; a table breaking either is refused."""
    assert [t.index for t in cost_terms.COST_TERMS] == list(range(cost_terms.N_TERMS))
    assert cost_terms.TERM_NAMES == tuple(t.name for t in cost_terms.COST_TERMS)
    table = cost_terms.COST_TERMS
    with pytest.raises(ValueError, match="index 3, but it is row 2"):
        cost_terms.check_table(table[:2] + table[3:])
    with pytest.raises(ValueError, match=r"\['damping'\]: each name must appear once"):
        cost_terms.check_table(table + (table[1]._replace(index=len(table)),))
    with pytest.raises(ValueError, match="lower-case identifier"):
        cost_terms.check_table((table[0]._replace(name="Tracking"),))
    with pytest.raises(KeyError, match="no cost term 'friction'"):
        cost_terms.term_index("friction")


@pytest.mark.parametrize("precision", PRECISIONS)
def test_kernel_constants_and_reference_follow_the_table(precision):
    """Each kernel build has TERM_<NAME> = the row's index, for every row and nothing else, and its per-term vector
    is T long; the NumPy twin names its terms in the table's order."""
    ks = kernel_set(precision)
    consts = {k: v for k, v in vars(ks.costs).items() if k.startswith("TERM_") and isinstance(v, int)}
    assert consts == {f"TERM_{t.name.upper()}": t.index for t in cost_terms.COST_TERMS}
    assert ks.costs.N_TERMS == ks.update.vec_terms._length_ == cost_terms.N_TERMS
    assert ks.update.vec_sample._length_ == cost_terms.N_TERMS + 3
    assert ref.TERM_NAMES == cost_terms.TERM_NAMES and ref.N_TERMS == cost_terms.N_TERMS


def test_config_sections_agree_with_the_table():
    """Every row's section exists in the config (a cost section with its ``enabled`` switch, or mppi.informed for the
    guide's weight), and every cost section of the config is some row's."""
    cfg = Config()
    for term in cost_terms.COST_TERMS:
        obj = section(cfg, term.section)
        assert dataclasses.is_dataclass(obj), term
        if term.section.startswith("cost."):
            assert isinstance(obj.enabled, bool), term
        else:
            assert term.section == "mppi.informed" and hasattr(obj, "guide_w"), term
    sections = {f"cost.{f.name}" for f in dataclasses.fields(CostConfig)
                if dataclasses.is_dataclass(getattr(cfg.cost, f.name))}
    assert sections == {t.section for t in cost_terms.COST_TERMS if t.section.startswith("cost.")}


def test_every_slot_is_written_by_the_kernel_and_switched_by_its_section(chain, rng):
    """With every term exercised, each slot's totals are non-zero and equal the reference's (so a row whose kernel
    never writes its slot fails here), the accounting names them by the table, and turning off a row's config
    section zeroes its slot (limit_pos and limit_vel share cost.limits) and leaves the others' slots alone."""
    planner, expect = solve_every_term(chain, rng, [])
    totals = planner.last_costs()[2]
    assert totals.shape == (32, cost_terms.N_TERMS)
    for term in cost_terms.COST_TERMS:
        assert np.abs(totals[:, term.index]).max() > 0.0, term.name
        # the guide pulls to the kernel's own IK target, the reference to its own: 1e-9 (tests/test_informed.py)
        np.testing.assert_allclose(totals[:, term.index], expect.term_costs[:, term.index], rtol=1e-9, atol=1e-9,
                                   err_msg=term.name)
    breakdown = planner.term_breakdown()
    assert list(breakdown["best"]) == list(breakdown["weighted"]) == list(cost_terms.TERM_NAMES)
    assert [breakdown["best"][n] for n in cost_terms.TERM_NAMES] == totals[breakdown["best_sample"]].tolist()
    for term in cost_terms.COST_TERMS:
        seed = int(rng.integers(2**31))
        on, _ = solve_every_term(chain, np.random.default_rng(seed), [])
        off, _ = solve_every_term(chain, np.random.default_rng(seed), [switch_off(term)])
        t_on, t_off = on.last_costs()[2], off.last_costs()[2]
        shared = [t.index for t in cost_terms.COST_TERMS if t.section == term.section]
        assert (t_off[:, shared] == 0.0).all() and (t_on[:, shared] != 0.0).any(), term.name
        rest = [i for i in range(cost_terms.N_TERMS) if i not in shared]
        np.testing.assert_array_equal(t_off[:, rest], t_on[:, rest], err_msg=term.name)


def test_a_row_without_kernel_stops_the_kernels_import():
    """A row added to the table with no TERM_<NAME> constant in kernels/costs.py: importing the kernels raises,
    naming the term and what to add."""
    code = ("import shared.cost_terms as ct\n"
            f"ct.COST_TERMS = ct.COST_TERMS + (ct.CostTerm{tuple(EXTRA)!r},)\n"
            "import solver_side.kernels.costs\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert f"RuntimeError: cost term 'friction' (slot {EXTRA.index}, shared/cost_terms.py) has no kernel: declare " \
           "TERM_FRICTION in solver_side/kernels/costs.py" in proc.stderr, proc.stderr[-2000:]


def test_a_row_without_twin_stops_the_reference(chain, rng, monkeypatch):
    """A row added to the table with no NumPy twin: reference.solve raises, naming the term."""
    # (no network or goal-time target to pass)
    cfg = load_config(overrides=["cost.self_collision.enabled=false", 'mppi.goal_ik.mode="off"'])
    q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
    du = rng.normal(0.0, 1.0, (8, chain.dof))
    assert ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du).term_costs.shape == (8, cost_terms.N_TERMS)
    monkeypatch.setattr(cost_terms, "COST_TERMS", cost_terms.COST_TERMS + (EXTRA,))
    with pytest.raises(ValueError, match=r"no value given for \['friction'\]"):
        ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du)

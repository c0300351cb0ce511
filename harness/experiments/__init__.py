"""The paper's experiments, re-run through the robot loop's own tick (harness.closed_loop), one module each, and the
results page docs/results.md rendered from what they measured (``simppi-reproduce``, ``scripts/reproduce.py``).

``sizes``: how big each runs; ``runner``: running closed loops, in worker processes where runs are independent;
``table2`` ... ``goals``: one experiment each (a function ``(Runner, Sizes) -> result dict``); ``plots``; ``page``:
the registry ``EXPERIMENTS`` and the page; ``cli``: the command line.
"""

from .page import EXPERIMENTS, render, run_experiment
from .runner import Runner
from .sizes import FULL, QUICK, Sizes

__all__ = ["EXPERIMENTS", "FULL", "QUICK", "Runner", "Sizes", "render", "run_experiment"]

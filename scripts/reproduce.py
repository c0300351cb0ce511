#!/usr/bin/env python3
"""Re-run the paper's experiments and write docs/results.md: the command line of harness.experiments (also
``simppi-reproduce``); ``--help`` lists the experiments and options."""

from harness.experiments.cli import main

if __name__ == "__main__":
    raise SystemExit(main())

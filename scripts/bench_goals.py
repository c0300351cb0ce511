#!/usr/bin/env python3
"""Random reachable 6-D goals: how many does the controller reach, how fast, and does it stay safe on the way?
The command line of harness.random_goals (also ``simppi-bench-goals``); ``--help`` says what it measures."""

from harness.random_goals import main

if __name__ == "__main__":
    raise SystemExit(main())

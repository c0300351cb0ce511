#!/usr/bin/env python3
"""Fit each link of an arm with a few spheres that cover its collision geometry (the shipped
shared/data/<arm>_link_spheres*.json): the command line of harness.sphere_fit (also ``simppi-fit-spheres``).
``--help`` lists the options; docs/link_spheres.md describes the fit and its measured coverage."""

from harness.sphere_fit.cli import main

if __name__ == "__main__":
    raise SystemExit(main())

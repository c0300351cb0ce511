#!/usr/bin/env python3
"""Derive everything an arm file needs (start pose, self-collision network, link spheres) into a folder of yours:
the command line of harness.arm_setup (also ``simppi-arm``; docs/arms.md).

    python scripts/simppi_arm.py docs/arm_files/xarm7.toml --out out/xarm7
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.arm_setup.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Generate ZeroMQ CURVE key pairs for the link (``simppi-keygen`` runs the same code).

    python scripts/keygen.py keys/ solver robot1     # keys/solver.key, keys/solver.key_secret, keys/robot1.key, ...

Then put the robots' public keys (NAME.key) into a directory of their own and configure both sides:

    [server]  curve_secret_key = "keys/solver.key_secret"    curve_authorized_keys = "keys/robots"
    [robot]   curve_secret_key = "keys/robot1.key_secret"    curve_server_key = "keys/solver.key"

Secret key files are written with mode 0600; copy each only to the host that needs it.
"""

from __future__ import annotations

import sys

from solver_side.cli import keygen_main

if __name__ == "__main__":
    sys.exit(keygen_main())

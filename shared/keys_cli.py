"""``simppi-keys``: the key store's commands (shared.keystore; docs/auth.md).

On one host nothing is needed: the solver, the robot and the goal clients make their pairs on first use and find
each other's public keys in the same store. For two hosts, copy the public keys across:

    solver host$ simppi-keys export solver solver.key          # then copy solver.key to the robot's host
    robot host$  simppi-keys import solver solver.key          # the solver the robot connects to
    robot host$  simppi-keys export robot robot1.key           # then copy robot1.key to the solver's host
    solver host$ simppi-keys authorize robot robot1.key        # listed as robots/robot1.key: the solver accepts it

A goal client on a third host: ``export goal_client`` there and ``authorize goal_client`` on the robot's host;
``export robot`` on the robot's host and ``import robot`` on the client's. ``export`` makes the pair first if this
host has none. Public keys only ever leave a host; secret keys stay in the store (mode 0600, the store 0700).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.keystore import LISTS, PAIRS, SERVES, KeyStore, keys_dir


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simppi-keys", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--keys", default="", metavar="DIR", help="the key store (default: $SIMPPI_KEYS, else "
                   "~/.config/simppi/keys)")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("show", help="the store's path, its pairs and the keys each list accepts")
    export = sub.add_parser("export", help="write ROLE's public key to FILE (or print it), making the pair if "
                            "this host has none")
    export.add_argument("role", choices=PAIRS)
    export.add_argument("file", nargs="?", help="where to write the public key (default: standard output)")
    imp = sub.add_parser("import", help="take FILE as the public key of the server this host connects to: the "
                         "solver's (on a robot's host) or the robot's (on a goal client's host)")
    imp.add_argument("role", choices=("solver", "robot"))
    imp.add_argument("file")
    auth = sub.add_parser("authorize", help="list FILE, a robot's or goal client's public key, so that this host's "
                          "solver (robot) or live-goal endpoint (goal_client) accepts it")
    auth.add_argument("role", choices=tuple(LISTS))
    auth.add_argument("file")
    auth.add_argument("--name", help="its name in the list (default: FILE's name without .key)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    store = KeyStore(keys_dir(args.keys), "--keys")
    if args.command == "export":
        store.pair(args.role)
        text = store.path(args.role).read_text()
        if args.file:
            Path(args.file).write_text(text)
            print(f"simppi-keys: wrote the {args.role}'s public key to {args.file} (from {store.path(args.role)})")
        else:
            sys.stdout.write(text)
    elif args.command == "import":
        target = store.import_server(args.role, args.file)
        print(f"simppi-keys: {target} is now the {args.role}'s public key")
    elif args.command == "authorize":
        name = args.name or Path(args.file).name.removesuffix(".key")
        target = store.authorize(args.role, args.file, name)
        print(f"simppi-keys: listed {target}: the {SERVES[LISTS[args.role]]} of this host accepts it (a running "
              "one from its next handshake)")
    else:
        show(store)
    return 0


def show(store: KeyStore) -> None:
    """Print the store: its path, each pair or public key it holds, and the keys each list accepts."""
    print(f"key store {store.root}")
    for role in PAIRS:
        if store.path(role, secret=True).exists():
            print(f"  {role}: own pair ({store.path(role, secret=True).name}, {store.path(role).name})")
        elif store.path(role).exists():
            print(f"  {role}: public key only, imported ({store.path(role).name})")
    for folder, server in SERVES.items():
        listed = sorted(f.name for f in (store.root / folder).glob("*.key")) if (store.root / folder).is_dir() else []
        print(f"  {folder}/ (accepted by the {server}): {', '.join(listed) if listed else 'none'}")


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()

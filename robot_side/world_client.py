"""``simppi-world``: add, move and remove the world's obstacles while the arm moves (shared.goal_protocol, over the
robot's live endpoint ``robot.goal_endpoint``, the one ``simppi-goal`` uses).

    simppi-world --endpoint tcp://robot:5560 add sphere 1 --position 0.5 0.0 0.3 --radius 0.05
    simppi-world --endpoint tcp://robot:5560 add box 2 --position 0.4 0.3 0.2 --half-extents 0.1 0.05 0.2
    simppi-world --endpoint tcp://robot:5560 add capsule 3 --position 0.5 -0.3 0.4 --radius 0.04 --half-length 0.1 \\
                 --quaternion 0.7071 0.7071 0 0 --velocity 0 0.05 0
    simppi-world --endpoint tcp://robot:5560 move 1 --position 0.5 0.1 0.3 --velocity 0 0 0
    simppi-world --endpoint tcp://robot:5560 remove 2
    simppi-world --endpoint tcp://robot:5560 load scene.toml        # every obstacle of a scene file (--scene format)
    simppi-world --endpoint tcp://robot:5560 clear
    simppi-world --endpoint tcp://robot:5560 list                   # the obstacles now, at the current tick

Each reply is printed as one JSON line; the exit status is 1 when the robot refused any request (its reply's
``reason`` and ``detail`` say why; nothing was changed by it).
"""

from __future__ import annotations

import argparse
import json
import sys

from robot_side.goal_client import GoalClient, add_auth_arguments, curve_from_args
from shared.errors import ConfigError
from shared.world import KINDS, load_scene


def _vector(n: int, names: tuple[str, ...]):
    return {"type": float, "nargs": n, "metavar": names}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simppi-world", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--endpoint", required=True, help="the robot's live endpoint (robot.goal_endpoint)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for each reply (default 2)")
    add_auth_arguments(p)
    sub = p.add_subparsers(dest="command", required=True)
    add = sub.add_parser("add", help="a new obstacle")
    add.add_argument("kind", choices=KINDS)
    add.add_argument("id", type=int, help="its id (an integer in [0, 2^31), not in use)")
    add.add_argument("--position", required=True, **_vector(3, ("X", "Y", "Z")), help="centre [m], base frame")
    add.add_argument("--quaternion", **_vector(4, ("QW", "QX", "QY", "QZ")), help="orientation (w, x, y, z)")
    add.add_argument("--velocity", **_vector(3, ("VX", "VY", "VZ")), help="linear velocity [m/s]")
    add.add_argument("--radius", type=float, help="sphere, capsule [m]")
    add.add_argument("--half-extents", **_vector(3, ("HX", "HY", "HZ")), help="box [m]")
    add.add_argument("--half-length", type=float, help="capsule: half its segment's length along its z [m]")
    move = sub.add_parser("move", help="a new pose and/or velocity for an obstacle, from now on")
    move.add_argument("id", type=int)
    move.add_argument("--position", **_vector(3, ("X", "Y", "Z")))
    move.add_argument("--quaternion", **_vector(4, ("QW", "QX", "QY", "QZ")))
    move.add_argument("--velocity", **_vector(3, ("VX", "VY", "VZ")))
    remove = sub.add_parser("remove", help="remove an obstacle")
    remove.add_argument("id", type=int)
    load = sub.add_parser("load", help="add every obstacle of a TOML scene file")
    load.add_argument("file")
    sub.add_parser("clear", help="remove every obstacle")
    sub.add_parser("list", help="print the obstacles now")
    return p


def _obstacle_fields(args: argparse.Namespace) -> dict:
    fields: dict = {"id": args.id, "kind": args.kind, "position": args.position}
    for name, value in (("quaternion", args.quaternion), ("velocity", args.velocity), ("radius", args.radius),
                        ("half_extents", args.half_extents), ("half_length", args.half_length)):
        if value is not None:
            fields[name] = value
    return fields


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if not (args.timeout > 0 and args.timeout < 1e6):
        raise ConfigError("--timeout", args.timeout, "a finite number of seconds > 0")
    curve = curve_from_args(args)
    requests: list[tuple[str, dict]]
    if args.command == "add":
        requests = [("obstacle_add", {"obstacle": _obstacle_fields(args)})]
    elif args.command == "move":
        fields = {k: v for k, v in (("position", args.position), ("quaternion", args.quaternion),
                                    ("velocity", args.velocity)) if v is not None}
        requests = [("obstacle_move", {"id": args.id, **fields})]
    elif args.command == "remove":
        requests = [("obstacle_remove", {"id": args.id})]
    elif args.command == "load":
        requests = [("obstacle_add", {"obstacle": ob.as_dict()}) for ob in load_scene(args.file)]
    elif args.command == "clear":
        requests = [("world_clear", {})]
    else:
        requests = [("world_query", {})]
    client = GoalClient(args.endpoint, args.timeout, curve=curve, auth=args.auth)
    failed = 0
    try:
        for kind, fields in requests:
            reply = client.request(kind, **fields)
            print(json.dumps(reply), flush=True)
            failed += not reply["ok"]
    finally:
        client.close()
    return 1 if failed else 0


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()

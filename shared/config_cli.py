"""``simppi-config``: the configuration as TOML, the defaults or the effective one of a file and overrides.

    simppi-config show                                       # every default, as a TOML file would set it
    simppi-config show --config my.toml --set mppi.samples=256
    simppi-config show --set 'model.robot="ur5"' --section mppi    # one table: the UR5's own defaults included
    simppi-config show --config my.toml > effective.toml     # loading effective.toml gives the same configuration
    simppi-config presets                                    # the shipped presets (shared/presets/*.toml) and files
    simppi-config show --config "$(simppi-config presets --path paper)"   # the paper's settings, in full

What it prints is the configuration the solver and robot commands would build from the same ``--config`` and
``--set`` (shared.config.load_config: defaults, then the file, then the overrides, the chosen arm's own defaults
under both), every field of every table, so it loads back to an equal configuration. A bad file or override is
refused as everywhere else: one line naming the field and what would be valid (a misspelt key gets the nearest
names), exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any

from shared.config import Config, known_keys, load_config, preset_names, preset_path
from shared.errors import ConfigError


def config_tables(cfg: Config) -> dict[str, Any]:
    """The configuration as nested tables of TOML values (tuples as arrays), in the dataclasses' field order."""

    def table(obj: Any) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                out[f.name] = table(value)
            elif isinstance(value, tuple):
                out[f.name] = list(value)
            else:
                out[f.name] = value
        return out

    return table(cfg)


def config_toml(cfg: Config, section: str | None = None) -> str:
    """``cfg`` (or its table ``section``, dotted: ``cost.tracking``) as TOML text that load_config reads back."""
    import tomli_w

    tables = config_tables(cfg)
    if section is None:
        return _one_line_arrays(tomli_w.dumps(tables))
    node: Any = tables
    path: list[str] = []
    for part in section.split("."):
        here = ".".join(path)
        if part in node and not isinstance(node[part], dict):
            raise ConfigError("--section", section, f"a table ({'.'.join([*path, part])} is a value)")
        if part not in node:
            raise ConfigError("--section", section, known_keys(part, [k for k, v in node.items()
                                                                      if isinstance(v, dict)], here))
        node = node[part]
        path.append(part)
    for part in reversed(path):  # nested back under its own name, so the text is a valid partial config file
        node = {part: node}
    return _one_line_arrays(tomli_w.dumps(node))


def _one_line_arrays(text: str) -> str:
    """tomli_w's arrays (one item a line) on one line each: ``sigma = [2.0, 2.0, ...]`` (the configuration's
    arrays hold scalars only; joining the items' own literals keeps the text the same TOML)."""
    out: list[str] = []
    items: list[str] | None = None
    for line in text.splitlines():
        if items is None and line.endswith(" = ["):
            out.append(line)
            items = []
        elif items is not None and line == "]":
            out[-1] += ", ".join(items) + "]"
            items = None
        elif items is not None:
            items.append(line.strip().removesuffix(","))
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simppi-config", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    show = sub.add_parser("show", help="print the configuration as TOML (the defaults without --config / --set)")
    show.add_argument("--config", metavar="FILE", help="TOML configuration file")
    show.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                      help="override one configuration value, TOML syntax (repeatable), e.g. mppi.samples=256")
    show.add_argument("--section", metavar="TABLE", help="print only this table (e.g. mppi, cost.tracking)")
    presets = sub.add_parser("presets", help="list the shipped presets: name, file, what it is (the file's first "
                                             "comment line); each file loads with --config")
    presets.add_argument("--path", metavar="NAME", help="print only the file of preset NAME")
    return p


def presets_text() -> str:
    """One line per shipped preset: its name, its file, and its file's first comment line."""
    lines = []
    for name in preset_names():
        path = preset_path(name)
        first = next((line.lstrip("# ").strip() for line in path.read_text().splitlines() if line.startswith("#")),
                     "")
        lines.append(f"{name:<12} {path}\n    {first}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.command == "presets":
        sys.stdout.write(f"{preset_path(args.path)}\n" if args.path is not None else presets_text())
        return 0
    cfg = load_config(args.config, args.overrides)
    sys.stdout.write(config_toml(cfg, args.section))
    return 0


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()

"""Command-line pieces both sides share: config file + overrides, JSON output, logging, clean errors."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

from shared.config import Config, load_config
from shared.errors import ConfigError, SimppiError


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE",
                        help="TOML configuration file (docs/configuration.md; presets: shared/presets/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override one configuration value, TOML syntax (repeatable), e.g. mppi.samples=256")
    parser.add_argument("--arm", metavar="FILE", help="an arm file (TOML, docs/arms.md): the arm both sides drive "
                        "(model.arm; default model.robot's shipped arm, the FR3)")
    parser.add_argument("--endpoint", help="ZeroMQ endpoint (default tcp://127.0.0.1:5555)")
    parser.add_argument("--json", metavar="PATH", help="write this side's summary as JSON at exit")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="logging level (default WARNING)")


def build_config(args: argparse.Namespace, values: dict[str, Any]) -> Config:
    """The configuration of a solver or robot process: an arm of shared.arms.arms that runs as two processes."""
    from shared.arms import arms

    if getattr(args, "arm", None):
        values = {**values, "model.arm": args.arm}
    cfg = load_config(args.config, args.overrides, values)
    if not arms[cfg.model.robot].processes:
        raise ConfigError("model.robot", cfg.model.robot, f"one of {tuple(n for n, a in arms.items() if a.processes)} "
                          f"for the solver and robot processes ({cfg.model.robot} runs in one process: "
                          "scripts/reproduce.py table2)")
    say_arm_notes(cfg)
    return cfg


def say_arm_notes(cfg: Config) -> list[str]:
    """Say at start, on stderr, what the configured arm lacks (shared.arms.ArmDescription.notes: the cost terms and
    checks that are off for it, plant dynamics that are defaults); the lines said."""
    from shared.arms import arms

    lines = arms[cfg.model.robot].notes()
    for line in lines:
        print(f"note: {line}", file=sys.stderr)
    return lines


def check_writable(path: str | None, flag: str) -> None:
    """Fail now (ConfigError naming ``flag``) if ``path`` cannot be written at exit: checked before anything moves,
    so a run is never lost to a bad output path. Creates the folder; leaves an existing file untouched."""
    if not path:
        return
    target = Path(path)
    if target.is_dir():
        raise ConfigError(flag, path, "a file path, not a directory")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        probe = target.parent / f".{target.name}.{os.getpid()}.probe"
        probe.open("wb").close()
        probe.unlink()
    except (FileExistsError, NotADirectoryError):
        raise ConfigError(flag, path, "a path whose folders are directories (one of them is a file)") from None
    except OSError as exc:
        raise ConfigError(flag, path, f"a path this process can write ({exc.strerror or exc})") from None
    if target.is_dir() or not target.name or target.name in (".", ".."):
        raise ConfigError(flag, path, "a file path, not a directory")
    if target.exists() and not os.access(target, os.W_OK):
        raise ConfigError(flag, path, "a path this process can write (the file exists and is read-only)")


def write_atomic(path: str | Path, write) -> None:
    """``write(file)`` into a temporary file beside ``path``, then rename it over ``path``: a reader sees the old
    file or the complete new one, never a part."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json(path: str | None, data: dict) -> None:
    if path:
        text = json.dumps(data, indent=2, default=_jsonable) + "\n"
        write_atomic(path, lambda fh: fh.write(text.encode()))


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


EXIT_DATA_LOST = 4  # both commands: an output (--json, --trace, --record, --dump) could not be written whole
INTERRUPTED_EXIT = 130  # the shell's code for a process ended by SIGINT (128 + 2)


def run_main(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run a CLI main; a SimppiError (bad config, bad flag, timeout) prints one clear line and exits 2. A Ctrl-C
    that arrives before the command has installed its own signal handling (while it imports Warp, MuJoCo or
    Pinocchio, or builds its kernels: nothing has moved yet) prints one line and exits 130, not a traceback."""
    try:
        return main(argv)
    except SimppiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted (Ctrl-C) while starting up, before anything moved", file=sys.stderr)
        return INTERRUPTED_EXIT


class RepeatFilter(logging.Filter):
    """Repeated log lines held back: of the records of one logger, level and message template (its arguments may
    differ), at most one per ``window_s``; the next one let through says how many like it were held back. Bounded by
    the number of distinct templates in the code."""

    def __init__(self, window_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.window_s = window_s
        self.clock = clock
        self._seen: dict[tuple, list] = {}  # key -> [when the last one went out, how many held back since]

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, record.levelno, record.msg if isinstance(record.msg, str) else type(record.msg))
        now = self.clock()
        seen = self._seen.get(key)
        if seen is not None and now - seen[0] < self.window_s:
            seen[1] += 1
            return False
        if seen is not None and seen[1]:
            record.msg = (f"{record.getMessage()} ({seen[1]} more like this held back in the last "
                          f"{now - seen[0]:.1f} s)")
            record.args = ()
        self._seen[key] = [now, 0]
        return True


def setup_logging(level: str) -> None:
    """The commands' logging to stderr, repeated lines held back (RepeatFilter: at most one a second per kind)."""
    logging.basicConfig(level=getattr(logging, level), format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, RepeatFilter) for f in handler.filters):
            handler.addFilter(RepeatFilter())

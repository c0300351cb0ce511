"""shared.cli: what both commands share; here the holding back of repeated log lines."""

from __future__ import annotations

import logging

from shared.cli import RepeatFilter


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def record(msg: str, *args, name: str = "simppi.test", level: int = logging.WARNING) -> logging.LogRecord:
    return logging.LogRecord(name, level, __file__, 1, msg, args, None)


def test_repeated_lines_are_held_back_and_counted_once_the_window_passes():
    """Five of one template in a millisecond (different arguments): the first goes out, four are held back; the
    first after the window says "4 more like this held back"; others (another template, level or logger) are
    never held back by it."""
    clock = Clock()
    f = RepeatFilter(window_s=1.0, clock=clock)
    out = []
    for i in range(5):
        r = record("reply for seq %d not sent (#%d)", 10 + i, i + 1)
        clock.t += 0.0002
        if f.filter(r):
            out.append(r.getMessage())
    assert out == ["reply for seq 10 not sent (#1)"]
    assert f.filter(record("another line %s", "x")) and f.filter(record("reply for seq %d not sent (#%d)", 1, 1,
                                                                        level=logging.ERROR))
    assert f.filter(record("reply for seq %d not sent (#%d)", 1, 1, name="simppi.other"))
    clock.t += 1.0
    r = record("reply for seq %d not sent (#%d)", 99, 6)
    assert f.filter(r)
    assert r.getMessage() == "reply for seq 99 not sent (#6) (4 more like this held back in the last 1.0 s)"
    clock.t += 1.5
    r = record("reply for seq %d not sent (#%d)", 100, 7)
    assert f.filter(r) and r.getMessage() == "reply for seq 100 not sent (#7)"  # none held back since


def test_a_message_with_a_percent_sign_stays_intact():
    """The count is appended to the formatted message, so a '%' in the arguments cannot break the formatting."""
    clock = Clock()
    f = RepeatFilter(window_s=1.0, clock=clock)
    assert f.filter(record("load %s", "100%"))
    assert not f.filter(record("load %s", "50%"))
    clock.t += 2.0
    r = record("load %s", "75%")
    assert f.filter(r) and r.getMessage() == "load 75% (1 more like this held back in the last 2.0 s)"

"""robot_side.cli.ProgressLine: a terminal that takes no output never blocks the loop that reports progress."""

from __future__ import annotations

import threading

from robot_side.cli import ProgressLine


class StuckTerminal:
    """A stream whose writes block until ``release`` is set (a terminal paused with Ctrl-S, a full pty buffer)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()
        self.text: list[str] = []

    def write(self, s: str) -> None:
        self.entered.set()
        self.release.wait()
        self.text.append(s)

    def flush(self) -> None:
        pass


def test_a_stuck_terminal_blocks_the_writer_not_the_caller_and_the_latest_line_wins():
    """The first line's write blocks; the next 100 calls all return while it still blocks (the terminal is let go
    only after them, or by a 60 s timer should a call block). Released, the terminal gets the first line, the last
    one, and nothing in between; end() closes the line with a newline."""
    term = StuckTerminal()
    line = ProgressLine(term)
    timer = threading.Timer(60.0, term.release.set)
    timer.start()
    line(1.0, 100.0, 1.0, 0, 0.001, 0.01)
    assert term.entered.wait(10.0)  # the writer is now inside the stuck write
    for t in range(2, 102):
        line(float(t), 100.0, float(t), 3, 0.002, 0.02)
    assert not term.release.is_set()  # every call returned with the terminal still stuck
    timer.cancel()
    term.release.set()
    line.end(timeout_s=30.0)
    assert len(term.text) == 3, term.text
    assert term.text[0].startswith("\rsimppi-robot: 1 of 100 s")
    assert term.text[1].startswith("\rsimppi-robot: 101 of 100 s (wall 101 s), goal 3: error 2.0 mm / 0.020 rad")
    assert term.text[2] == "\n"


def test_end_gives_up_on_a_terminal_that_never_takes_output():
    """end() returns after its timeout with the writer still stuck, and writes no newline after it."""
    term = StuckTerminal()
    line = ProgressLine(term)
    line(1.0, 2.0, 1.0, 0, 0.001, 0.01)
    assert term.entered.wait(10.0)
    line.end(timeout_s=0.2)
    assert term.text == []
    term.release.set()

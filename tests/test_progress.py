"""The progress bar draws frames on a terminal only: logs, pipes and captured output (CI, the
gallery pages of the documentation) get one plain line per stage, or nothing."""

import io

from fpd_control._progress import Progress


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


def run(stream, **kw):
    with Progress(4, "rounds", stream=stream, every=0.0, **kw) as bar:
        for _ in range(4):
            bar.update()
        bar.postfix = "converged"
    return stream.getvalue()


def test_a_stream_that_is_not_a_terminal_gets_one_plain_line():
    text = run(io.StringIO())
    assert "\r" not in text and "#" not in text
    assert text.count("\n") == 1 and text.endswith("\n")
    assert text.startswith("rounds: 4/4 in ") and text.rstrip().endswith("s  converged")


def test_a_terminal_gets_the_bar_redrawn_in_place():
    frames = run(Terminal()).split("\r")
    assert frames[0] == "" and len(frames) >= 5  # the first frame, then one per update
    assert frames[1].startswith("rounds [" + "." * 30 + "] 0/4")
    assert frames[-1].startswith("rounds [" + "#" * 30 + "] 4/4")
    assert frames[-1].endswith("  converged\n") and all("\n" not in f for f in frames[:-1])


def test_disabled_writes_nothing_anywhere():
    assert run(io.StringIO(), enabled=False) == ""
    assert run(Terminal(), enabled=False) == ""


def test_a_stream_without_isatty_or_a_closed_one_is_not_a_terminal():
    class Bare:
        def __init__(self):
            self.parts = []

        def write(self, s):
            self.parts.append(s)

        def flush(self):
            pass

    bare = Bare()
    with Progress(2, "simulate", stream=bare) as bar:
        bar.update(2)
    assert "".join(bare.parts).startswith("simulate: 2/2 in ")
    closed = io.StringIO()
    closed.close()
    assert not Progress(1, stream=closed).live

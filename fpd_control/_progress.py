"""A dependency-free text progress bar for long computations (design rounds, Monte Carlo)."""

import sys
import time

__all__ = ["Progress"]


def _is_terminal(stream):
    """Whether ``stream`` is an interactive terminal (a closed or odd stream is not)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class Progress:
    """Context manager showing the progress of ``total`` steps on ``stream``.

    On a terminal it redraws ``desc [#####.....] k/total  elapsed  postfix`` in place (a
    carriage return before each frame). On anything else (a file, a pipe, a CI log, the
    output a documentation build captures) it writes one plain line when the block ends,
    ``desc: k/total in elapsed  postfix``, and no frames. ``Progress(total, desc,
    enabled=False)`` writes nothing, so library code can always use it and let the user's
    ``progress=`` argument decide.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()                      # not a terminal: one line at the end
    >>> with Progress(3, "rounds", stream=out) as bar:
    ...     for _ in range(3):
    ...         bar.update()
    >>> text = out.getvalue()
    >>> text.startswith("rounds: 3/3 in ") and "\\r" not in text and text.count("\\n") == 1
    True
    """

    def __init__(self, total, desc="", *, enabled=True, stream=None, width=30, every=0.1):
        self.total = total
        self.desc = desc
        self.enabled = bool(enabled)
        self.stream = sys.stderr if stream is None else stream
        self.live = self.enabled and _is_terminal(self.stream)
        self.width = width
        self.every = every
        self.count = 0
        self.postfix = ""
        self._start = self._last = None

    def __enter__(self):
        self._start = self._last = time.perf_counter()
        self._draw()
        return self

    def update(self, k=1, postfix=None):
        """Advance by ``k`` steps; ``postfix`` (str) is shown after the counter."""
        self.count += k
        if postfix is not None:
            self.postfix = postfix
        now = time.perf_counter()
        if now - self._last >= self.every or (self.total and self.count >= self.total):
            self._last = now
            self._draw()

    def _draw(self, end=""):
        """One frame of the bar, on a terminal only."""
        if not self.live:
            return
        elapsed = time.perf_counter() - self._start
        if self.total:
            filled = int(self.width * min(self.count, self.total) / self.total)
            bar = "#" * filled + "." * (self.width - filled)
            text = f"\r{self.desc} [{bar}] {self.count}/{self.total}  {elapsed:6.1f}s"
        else:
            text = f"\r{self.desc} {self.count}  {elapsed:6.1f}s"
        if self.postfix:
            text += f"  {self.postfix}"
        self.stream.write(text + end)
        self.stream.flush()

    def _line(self):
        """The one plain line of a stream that is not a terminal."""
        elapsed = time.perf_counter() - self._start
        count = f"{self.count}/{self.total}" if self.total else f"{self.count}"
        text = f"{self.desc}: {count} in {elapsed:.1f}s"
        if self.postfix:
            text += f"  {self.postfix}"
        self.stream.write(text + "\n")
        self.stream.flush()

    def __exit__(self, *exc):
        if self.live:
            self._draw(end="\n")
        elif self.enabled:
            self._line()
        return False

"""A dependency-free text progress bar for long computations (design rounds, Monte Carlo)."""

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Context manager printing ``desc [#####.....] k/total  elapsed`` to ``stream``.

    ``Progress(total, desc, enabled=False)`` prints nothing, so library code can always use
    it and let the user's ``progress=`` argument decide.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> with Progress(3, "rounds", stream=out) as bar:
    ...     for _ in range(3):
    ...         bar.update()
    >>> "3/3" in out.getvalue()
    True
    """

    def __init__(self, total, desc="", *, enabled=True, stream=None, width=30, every=0.1):
        self.total = total
        self.desc = desc
        self.enabled = bool(enabled)
        self.stream = sys.stderr if stream is None else stream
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
        if not self.enabled:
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

    def __exit__(self, *exc):
        self._draw(end="\n")
        return False

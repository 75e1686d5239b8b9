"""A dependency-free progress bar for long work, written to stderr."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from hexfault.closing import Closing


class Progress(Closing):
    """Show ``label [#####.....] done/total  elapsed  eta`` on a TTY, periodic lines otherwise.

    Use as a context manager; :meth:`update` advances by ``n`` items. ``close()`` is idempotent.
    """

    def __init__(
        self, total: int, label: str = "", stream: TextIO | None = None, enabled: bool = True
    ) -> None:
        self.total = max(int(total), 0)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.done = 0
        self._start = time.monotonic()
        self._last = 0.0
        self._closed = False
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        # Redraw at most 10 times a second on a TTY; every 5 s in logs so CI output stays short.
        interval = 0.1 if self._tty else 5.0
        if self.done >= self.total or now - self._last >= interval:
            self._last = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        if not self.enabled:
            return
        elapsed = now - self._start
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        text = (
            f"{self.label} [{bar}] {self.done}/{self.total}  "
            f"{elapsed:6.1f}s elapsed  eta {eta:6.1f}s"
        )
        if self._tty:
            self.stream.write("\r" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.enabled and self._tty:
            self._draw(time.monotonic())
            self.stream.write("\n")
            self.stream.flush()

"""Progress and status lines on stderr: a redrawn bar on a terminal, a line
every tenth of the way otherwise (CI logs), nothing when quiet."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """A progress line on stderr for a long run, redrawn at most every min_interval_s; silent when quiet."""

    def __init__(self, label: str, *, quiet: bool = False, stream: TextIO | None = None, min_interval_s: float = 0.2):
        self.label, self.quiet = label, quiet
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.min_interval_s = min_interval_s
        self._last = 0.0
        self._last_decile = -1
        self._t0 = time.monotonic()

    def __call__(self, done: int, total: int, extra: str = "") -> None:
        if self.quiet or total <= 0:
            return
        now = time.monotonic()
        frac = min(1.0, done / total)
        if self.tty:
            if now - self._last < self.min_interval_s and done < total:
                return
            self._last = now
            width = 30
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            self.stream.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}% {now - self._t0:6.1f}s {extra}\x1b[K")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile > self._last_decile:
                self._last_decile = decile
                self.stream.write(f"{self.label}: {100 * frac:3.0f}% ({now - self._t0:.1f}s) {extra}\n")
                self.stream.flush()

    def line(self, text: str) -> None:
        if not self.quiet:
            self.stream.write(("\r\x1b[K" if self.tty else "") + text + "\n")
            self.stream.flush()

"""A small progress bar: drawn on a terminal (stderr), silent in pipes or when quiet."""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, desc: str = "", *, enabled: bool | None = None, stream=None, rate: bool = True):
        self.total = max(int(total), 1)
        self.rate = rate
        self.desc = desc
        self.stream = stream or sys.stderr
        self.enabled = (self.stream.isatty() and not QUIET[0]) if enabled is None else enabled
        self.n = 0
        self._last = 0.0
        self._start = time.monotonic()

    def update(self, k: int = 1, force: bool = False):
        """Advance by ``k``; redrawn at most every 0.1 s (always with ``force`` and at the end)."""
        self.n += k
        now = time.monotonic()
        if self.enabled and (force or now - self._last > 0.1 or self.n >= self.total):
            self._last = now
            frac = min(self.n / self.total, 1.0)
            bar = "#" * int(frac * 30)
            rate = f" {self.n / max(now - self._start, 1e-9):6.1f}/s" if self.rate else ""
            self.stream.write(f"\r{self.desc} [{bar:<30}] {self.n}/{self.total}{rate}")
            self.stream.flush()

    def close(self):
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: set by the CLI's -q
QUIET = [False]

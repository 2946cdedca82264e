"""A one-line text progress bar on stderr (no extra dependency)."""
from __future__ import annotations

import sys
import time


class ProgressBar:
    """``ProgressBar(total, label)``; call ``update(done)``, then ``close()``."""

    def __init__(self, total: float, label: str = "", width: int = 30, stream=None, enabled: bool = True):
        self.total = total
        self.label = label
        self.width = width
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.start = time.perf_counter()
        self._last = -1.0

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        fraction = min(max(done / self.total, 0.0), 1.0) if self.total else 1.0
        filled = int(round(fraction * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r{self.label:<22} [{bar}] {100 * fraction:5.1f} %  {now - self.start:6.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.update(self.total)
            self.stream.write("\n")
            self.stream.flush()

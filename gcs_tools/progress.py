"""Progress of long work on stderr, with tqdm; quiet when stderr is not a terminal."""
from __future__ import annotations

import sys

from tqdm import tqdm


class ProgressBar:
    """``ProgressBar(total, label)``; call ``update(done)`` with the amount done so far, then ``close()``."""

    def __init__(self, total: float, label: str = "", enabled: bool = True, unit: str = "s"):
        disable = not enabled or not sys.stderr.isatty()
        self._bar = tqdm(total=total, desc=label, unit=unit, disable=disable, leave=True, dynamic_ncols=True,
                         bar_format="{desc:<22} {percentage:5.1f}% |{bar}| {n:.1f}/{total:.1f} {unit} "
                                    "[{elapsed}<{remaining}]")
        self._done = 0.0

    def update(self, done: float) -> None:
        step = done - self._done
        if step > 0:
            self._bar.update(step)
            self._done = done

    def close(self) -> None:
        self.update(self._bar.total)
        self._bar.close()

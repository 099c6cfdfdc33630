"""A minimal progress bar on stderr (no dependency): ``[#####.....] 3/8 fold S3 ppca 12.4 s``."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Counts steps and redraws one stderr line; silent when ``enabled`` is False.

    Args:
        total: number of steps.
        label: text before the bar.
        enabled: draw at all (off in tests and when stderr is not wanted).
        width: bar width in characters.
    """

    def __init__(self, total: int, label: str = "", enabled: bool = True, width: int = 24, stream=None) -> None:
        self.total, self.label, self.enabled, self.width = max(1, int(total)), label, enabled, width
        self.done = 0
        self.start = time.perf_counter()
        self.stream = stream or sys.stderr

    def update(self, note: str = "", step: int = 1) -> None:
        self.done = min(self.total, self.done + step)
        self.draw(note)

    def draw(self, note: str = "") -> None:
        if not self.enabled:
            return
        filled = int(self.width * self.done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\r{self.label} [{bar}] {self.done}/{self.total} {note[:40]:<40} {elapsed:6.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

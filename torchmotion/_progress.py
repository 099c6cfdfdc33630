"""Progress for the long commands: tqdm bars and log lines on stderr, and a wall/CPU stopwatch.

The library stays quiet by default: bars are drawn only when stderr is a terminal (tqdm's own rule) or when a
command asked for them with :func:`show_progress`, and log lines reach stderr only once a command called
:func:`log_to_stderr`. stdout keeps the commands' one-line summaries, which scripts and tests read.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field

from tqdm.auto import tqdm

__all__ = ["log", "progress", "show_progress", "log_to_stderr", "Stopwatch"]

#: the logger of every torchmotion stage ("aligning 94 squat demonstrations ...")
log = logging.getLogger("torchmotion")

_show: bool | None = None  # None: tqdm decides (a bar when stderr is a terminal)


def show_progress(enabled: bool | None) -> None:
    """Draw bars always (True), never (False) or when stderr is a terminal (None, the default)."""
    global _show
    _show = enabled


def progress(iterable=None, *, desc: str = "", total: int | None = None, unit: str = "it", leave: bool = False,
             enabled: bool = True):
    """A tqdm bar on stderr that follows :func:`show_progress` (``leave=False``: finished bars are erased).

    ``enabled=False`` turns this one bar off whatever :func:`show_progress` says.
    """
    disable = True if not enabled else None if _show is None else not _show
    return tqdm(iterable, desc=desc, total=total, unit=unit, leave=leave, file=sys.stderr, dynamic_ncols=True,
                disable=disable, mininterval=0.5)


class _AboveBars(logging.Handler):
    """Writes log records through tqdm, so that a line never cuts a bar in half."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def log_to_stderr(level: int = logging.INFO) -> None:
    """Send torchmotion's log lines to stderr (``HH:MM:SS message``); called once by the command line."""
    if any(isinstance(h, _AboveBars) for h in log.handlers):
        return
    handler = _AboveBars()
    handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", datefmt="%H:%M:%S"))
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False


@dataclass
class Stopwatch:
    """Wall and CPU time of this process since creation (CPU counts every thread: on 2 busy cores it can exceed wall;
    on a loaded shared machine wall time overstates the cost, CPU time does not)."""

    wall_start: float = field(default_factory=time.perf_counter)
    cpu_start: float = field(default_factory=time.process_time)

    @property
    def wall(self) -> float:
        return time.perf_counter() - self.wall_start

    @property
    def cpu(self) -> float:
        return time.process_time() - self.cpu_start

    def __str__(self) -> str:
        return f"{_clock(self.wall)} wall, {_clock(self.cpu)} CPU"


def _clock(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest:02d} s"

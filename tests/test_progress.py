"""The long commands' progress: bars and log lines on stderr, a wall/CPU stopwatch."""

from __future__ import annotations

import re
import time

from torchmotion import _progress


def test_stopwatch_counts_wall_and_cpu_time():
    clock = _progress.Stopwatch()
    end = time.process_time() + 0.05
    while time.process_time() < end:  # burn CPU
        pass
    time.sleep(0.05)  # wall only
    assert clock.cpu >= 0.05 and clock.wall >= clock.cpu - 0.01 and clock.wall >= 0.1
    assert re.fullmatch(r"[0-9.]+ s wall, [0-9.]+ s CPU", str(clock))
    assert _progress._clock(125.2) == "2 min 05 s"


def test_bars_follow_the_switch_and_log_lines_reach_stderr(capsys):
    try:
        _progress.show_progress(True)
        for _ in _progress.progress(range(3), desc="aligning"):
            pass
        assert "aligning" in capsys.readouterr().err
        _progress.show_progress(False)
        for _ in _progress.progress(range(3), desc="aligning"):
            pass
        assert "aligning" not in capsys.readouterr().err
        _progress.show_progress(True)
        for _ in _progress.progress(range(3), desc="aligning", enabled=False):
            pass
        assert "aligning" not in capsys.readouterr().err
    finally:
        _progress.show_progress(None)
    _progress.log_to_stderr()
    _progress.log_to_stderr()  # once only: no doubled lines
    _progress.log.info("fitting %d models", 2)
    captured = capsys.readouterr()
    assert captured.err.count("fitting 2 models") == 1 and captured.out == ""

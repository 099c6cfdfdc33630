"""Which temporary files the next atomic write deletes: only those of its own target whose writer is gone."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from torchmotion._atomic import LEGACY_TEMPORARY_AGE_S, atomic_open, remove_stale_temporaries


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid  # reaped: no process has this id (until the system reuses it)


def test_only_stale_temporaries_of_the_target_are_deleted(tmp_path):
    dead = _dead_pid()
    files = {
        f".out.csv.{dead}.abcd1234.tmp": True,  # killed writer of out.csv
        f".out.csv.{os.getpid()}.efgh5678.tmp": False,  # a write in progress in a live process
        ".out.csv.old12345.tmp": True,  # the older name without a pid, an hour old
        ".out.csv.new12345.tmp": False,  # the older name, fresh: maybe a live writer of an older torchmotion
        f".other.csv.{dead}.abcd1234.tmp": False,  # another target's
        f".out.csv.{dead}.abcd1234.tmp.keep": False,  # not a temporary name
    }
    for name in files:
        (tmp_path / name).write_text("partial")
    old = time.time() - LEGACY_TEMPORARY_AGE_S - 60
    os.utime(tmp_path / ".out.csv.old12345.tmp", (old, old))
    with atomic_open(tmp_path / "out.csv") as handle:
        handle.write("a,b\n")
    assert (tmp_path / "out.csv").read_text() == "a,b\n"
    for name, deleted in files.items():
        assert (tmp_path / name).exists() != deleted, name
    assert remove_stale_temporaries(tmp_path / "out.csv") == []

"""Atomic file writing: a temporary file in the destination folder, then ``os.replace``.

The temporary file of a target ``dir/name`` is ``dir/.name.<pid>.<random>.tmp``, ``<pid>`` the writing process.
A writer killed before its ``os.replace`` (``kill -9``, power loss) cannot delete its temporary file; the next
write of the same target deletes every temporary file of that target whose process is no longer running on this
machine, so killed saves do not pile up (a write in progress in another live process is left alone).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["atomic_open", "atomic_path", "remove_stale_temporaries"]

#: temporary files of torchmotion before the writer's pid was part of the name (``.name.<random>.tmp``) are
#: deleted once they are this old: no save runs that long, so such a file's writer is gone.
LEGACY_TEMPORARY_AGE_S = 3600.0


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    except OSError:
        return True
    return True


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Delete the temporary files that killed writers of ``path`` left behind; returns those deleted.

    A temporary file is stale when the process named in it is no longer running (or, for the older names
    without a pid, when it is older than :data:`LEGACY_TEMPORARY_AGE_S`). Files that vanish meanwhile (another
    writer cleaning up at the same time) are skipped.
    """
    path = Path(path)
    pattern = re.compile(r"^\." + re.escape(path.name) + r"\.(?:(\d+)\.)?[a-z0-9_]{8}\.tmp$")  # mkstemp: 8 chars
    removed = []
    try:
        siblings = list(os.scandir(path.parent))
    except OSError:
        return removed
    now = time.time()
    for entry in siblings:
        match = pattern.match(entry.name)
        if match is None:
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            if match.group(1) is not None:
                stale = not _process_alive(int(match.group(1)))
            else:
                stale = now - entry.stat(follow_symlinks=False).st_mtime > LEGACY_TEMPORARY_AGE_S
            if stale:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            continue
    return removed


def _temporary(path: Path) -> tuple[int, str]:
    remove_stale_temporaries(path)
    return tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """Open a temporary sibling of ``path`` for writing; on success move it onto ``path``, on error delete it.

    Readers never see half a file, and a failed write leaves the old file untouched. The new file gets the usual
    permissions (0666 minus the umask), not the 0600 of temporary files. Temporary files of ``path`` left by
    killed writers are deleted first (:func:`remove_stale_temporaries`).
    """
    path = Path(path)
    fd, tmp = _temporary(path)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary sibling path of ``path`` for writers that take a file name (``torch.jit.save``).

    On success it is moved onto ``path``; on error it is deleted and ``path`` is left untouched.
    """
    path = Path(path)
    fd, tmp = _temporary(path)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise

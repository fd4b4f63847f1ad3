"""Atomic file writes: a kill, a crash or a full disk leaves the old file or the new one.

Every file loadtwin writes for a user (logs, calibrations, machine files, weighing records,
tickets, figures, generated docs) goes through :func:`atomic_path`: the content is written to a
temporary file beside the destination (same folder, so the same file system), flushed to disk,
then renamed over it (``os.replace``, atomic on POSIX and Windows). On any error the temporary
file is removed and the destination is untouched.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path, *, fsync: bool = True) -> Iterator[Path]:
    """A temporary path to write instead of ``path``; it replaces ``path`` when the block ends
    without an error, and is removed otherwise.

    The temporary name keeps ``path``'s suffix (``.name.tmp-PID.suffix``), so that writers that
    choose a format by the suffix (matplotlib, pyarrow) write the right one. The folder is
    made if missing.

    Args:
        path: The destination.
        fsync: Flush the temporary file to disk before the rename (a power loss then cannot
            leave an empty file under the destination's name).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        if fsync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # gone already after the rename


def write_text_atomic(path: str | Path, text: str, *, newline: str | None = None) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_path`); returns the path.
    ``newline`` as :func:`open`'s (``""``: no translation, for CSV)."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline=newline) as fh:
        fh.write(text)
    return path


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`); returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path

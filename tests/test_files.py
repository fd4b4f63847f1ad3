"""Atomic writes (``loadtwin.files``): a failed write, a full disk or a ``kill -9`` in the
middle of a write leaves the old file whole, and no temporary file behind; the users' files
(calibration, log, machine file, ticket CSV) go through it."""

from __future__ import annotations

import errno
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from loadtwin.files import atomic_path, write_bytes_atomic, write_text_atomic


def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if ".tmp-" in p.name)


def test_write_replaces_whole_and_keeps_the_suffix(tmp_path: Path) -> None:
    p = tmp_path / "sub" / "cal.json"  # the folder is made
    write_text_atomic(p, "old\n")
    with atomic_path(p) as tmp:
        assert tmp.parent == p.parent and tmp.suffix == ".json" and tmp != p
        tmp.write_text("new\n")
        assert p.read_text() == "old\n"  # not before the block ends
    assert p.read_text() == "new\n" and _leftovers(p.parent) == []
    write_bytes_atomic(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    write_text_atomic(p, "a\r\nb\n", newline="")
    assert p.read_bytes() == b"a\r\nb\n"


def test_a_failed_write_leaves_the_old_file(tmp_path: Path) -> None:
    p = tmp_path / "tickets.csv"
    write_text_atomic(p, "good\n")
    with pytest.raises(OSError) as ei, atomic_path(p) as tmp, open(tmp, "w") as fh:
        fh.write("half a row")
        fh.flush()
        raise OSError(errno.ENOSPC, "No space left on device")  # a full disk mid-write
    assert ei.value.errno == errno.ENOSPC
    assert p.read_text() == "good\n" and _leftovers(tmp_path) == []
    with pytest.raises(ZeroDivisionError), atomic_path(tmp_path / "new.txt") as tmp:
        tmp.write_text("x")
        _ = 1 / 0
    assert not (tmp_path / "new.txt").exists() and _leftovers(tmp_path) == []


def test_kill_9_mid_write_leaves_the_old_file_whole(tmp_path: Path) -> None:
    """A child writes 40 MB slowly through ``write_text_atomic``'s machinery and is killed in
    the middle: the destination still holds the old content, byte for byte."""
    p = tmp_path / "machine.toml"
    old = "# the old machine file\n" * 1000
    write_text_atomic(p, old)
    child = textwrap.dedent(
        f"""
        import sys, time
        from loadtwin.files import atomic_path
        with atomic_path({str(p)!r}) as tmp, open(tmp, "w") as fh:
            for i in range(40_000):
                fh.write("x" * 1000)
                if i == 100:
                    fh.flush()
                    print("writing", flush=True)
                time.sleep(0.0005)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "writing"
    time.sleep(0.2)
    assert proc.poll() is None, "the child finished before the kill"
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert p.read_text() == old
    # the kill leaves its temporary file (nothing runs after SIGKILL); it is not the file
    assert all(n.startswith(".machine.tmp-") for n in _leftovers(tmp_path))


def test_users_files_go_through_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A log, a calibration file and a machine file whose write fails leave the old file."""
    import pandas as pd

    from loadtwin.estimation.calfile import write_calibration
    from loadtwin.io import logs
    from loadtwin.machine import load_machine
    from loadtwin.stability.weighing import write_machine

    cal = tmp_path / "cal.json"
    write_calibration(cal, {"method": "x"})
    before = cal.read_text()
    mach = tmp_path / "m.toml"
    write_machine(load_machine("reference"), mach)
    mach_before = mach.read_text()

    def fail(*a: object, **k: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("os.replace", fail)
    with pytest.raises(OSError):
        write_calibration(cal, {"method": "y"})
    with pytest.raises(OSError):
        write_machine(load_machine("compact"), mach)
    df = pd.DataFrame({"t": [0.0]})
    monkeypatch.setattr(logs, "validate_log", lambda *a, **k: None)
    with pytest.raises(OSError):
        logs.write_log(df, tmp_path / "log.parquet")
    assert cal.read_text() == before and mach.read_text() == mach_before
    assert not (tmp_path / "log.parquet").exists() and _leftovers(tmp_path) == []

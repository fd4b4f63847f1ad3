"""Shared fixtures: free local ports and a headless Debian chromium for browser tests.

Browser tests skip when /usr/bin/chromium (or the playwright package) is missing, except
when CI=true, where they fail: CI must not skip them silently.
"""

from __future__ import annotations

import os
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# Debian's chromium; LOADTWIN_CHROMIUM points elsewhere (other distros, or to test the skip).
CHROMIUM = Path(os.environ.get("LOADTWIN_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


BROWSER_NICE = 10
"""Scheduling niceness of the browser under test (its threads and its autogroup). Without a
GPU, chromium draws WebGL in software (about 1.3 cores for viser's 3D view), and as root it
raises its own threads' priority (nice -8); on a 2-core CI machine it then starves the 1 kHz
service it displays (measured: 449 packets shed at 500 Hz with the browser, 0 without). In
the field the display is another device; here the browser yields the CPU to the service."""


def _renice_chromium(stop: threading.Event, period: float = 1.0) -> None:
    """Every ``period`` s, set every thread of this user's chromium processes to
    :data:`BROWSER_NICE` (the browser starts threads as pages load)."""
    me = os.getuid()
    while not stop.wait(period):
        for proc in Path("/proc").iterdir():
            if not proc.name.isdigit():
                continue
            try:
                if proc.stat().st_uid != me or b"chromium" not in (proc / "cmdline").read_bytes():
                    continue
                # with autogroup scheduling (Linux default) the browser's session is its own
                # group, and groups share the CPU as equals whatever the threads' nice: the
                # group's nice is what counts
                ag = proc / "autogroup"
                if ag.exists() and not ag.read_text().rstrip().endswith(f"nice {BROWSER_NICE}"):
                    ag.write_text(str(BROWSER_NICE))
                for task in (proc / "task").iterdir():
                    tid = int(task.name)
                    if os.getpriority(os.PRIO_PROCESS, tid) != BROWSER_NICE:
                        os.setpriority(os.PRIO_PROCESS, tid, BROWSER_NICE)
            except (OSError, ValueError):  # gone meanwhile, or not ours
                continue


def _free_port(kinds: tuple[int, ...]) -> int:
    """A port on 127.0.0.1 that is free right now for every socket type in `kinds`."""
    for _ in range(100):
        with socket.socket(socket.AF_INET, kinds[0]) as s:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
            try:
                for kind in kinds[1:]:
                    with socket.socket(socket.AF_INET, kind) as t:
                        t.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port found")


@pytest.fixture
def free_tcp_port() -> int:
    return _free_port((socket.SOCK_STREAM,))


@pytest.fixture
def free_udp_port() -> int:
    return _free_port((socket.SOCK_DGRAM,))


@pytest.fixture
def free_port() -> int:
    """A port free for both TCP and UDP on 127.0.0.1."""
    return _free_port((socket.SOCK_STREAM, socket.SOCK_DGRAM))


def _unavailable(reason: str) -> None:
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{reason} (CI=true: browser tests must run, not skip)", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def chromium_browser() -> Iterator[Any]:
    """A headless Debian chromium driven by Playwright (sync API), one per test module.
    Playwright gives it a fresh temporary profile (user-data dir), deleted on close. Use
    ``browser.new_context()`` / ``new_page()`` in the test.

    Module scope on purpose: while Playwright's sync API is active, ``asyncio.run()`` fails
    in the main thread ("cannot be called from a running event loop"), so the browser must
    not outlive the browser test modules. Run asyncio services in a thread in those tests.
    """
    if not CHROMIUM.exists():
        _unavailable(f"{CHROMIUM} not found (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("playwright is not installed (pip install -e '.[test]')")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        stop = threading.Event()
        nicer = threading.Thread(target=_renice_chromium, args=(stop,), daemon=True)
        nicer.start()
        try:
            yield browser
        finally:
            stop.set()
            browser.close()

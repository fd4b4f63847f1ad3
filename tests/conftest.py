"""Shared fixtures: free local ports and a headless Debian chromium for browser tests.

Browser tests skip when /usr/bin/chromium (or the playwright package) is missing, except
when CI=true, where they fail: CI must not skip them silently.
"""

from __future__ import annotations

import contextlib
import os
import socket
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


SERVICE_NICE = -10
"""Scheduling niceness of the test process while a browser test runs (then restored).

Without a GPU, chromium draws WebGL in software (about 1.3 cores for viser's 3D view) and, as
root, raises its own threads' priority; on a 2-core CI machine the browser, the other xdist
worker and the 1 kHz service under test then want three cores. The service losing them makes
it shed packets (the page shows unknown); the browser losing them makes the page lag (measured:
0.2 DOM updates/s with the browser at nice 10). The other worker's tests do not depend on
timing, so the browser tests' own process (the service, the display, Playwright, and the
processes it starts: the replay sender, the browser) runs at a higher priority. In the field
the display is another device. Without the privilege (not root) the priority stays as it is."""


def _set_nice(value: int) -> int:
    """Set this thread's niceness (threads started later inherit it); returns the old one."""
    old = os.getpriority(os.PRIO_PROCESS, 0)
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, value)
    return old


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
    old_nice = _set_nice(SERVICE_NICE)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
            )
            try:
                yield browser
            finally:
                browser.close()
    finally:
        _set_nice(old_nice)

"""The operator display in a real (headless Debian) chromium: the numbers reach the DOM,
the status changes, enough updates per second arrive, and nothing is fetched from the
network.

DOM selector strategy: every number is an element with a ``data-testid`` (see
`loadtwin.display.readout.TESTIDS`), e.g. ``page.get_by_test_id("loadtwin-status")`` whose
text is ``Status: DANGER`` and whose ``data-status`` attribute is ``danger``; the whole
list is ``loadtwin-readout``. `parse_readout` turns the text back into numbers.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np
import pytest

from loadtwin.display import TESTIDS, OperatorDisplay, parse_readout
from loadtwin.display.sample_frames import demo_frame

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[1]


class Feeder(threading.Thread):
    """Offers frames at about 200 Hz: status ok with 300 kg until `go_danger` is set, then
    danger with 1400 kg and the arm raised."""

    def __init__(self, display: OperatorDisplay) -> None:
        super().__init__(name="test-feeder", daemon=True)
        self.display = display
        self.go_danger = threading.Event()
        self.stop = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            t = time.monotonic() - t0
            if self.go_danger.is_set():
                f = demo_frame(
                    t=t,
                    payload_kg=1400.0,
                    arm_angle=math.radians(30.0),
                    implement_angle=math.radians(30.0),
                    status="danger",
                )
            else:
                f = demo_frame(t=t, payload_kg=300.0, arm_angle=math.radians(-28.0))
            self.display.update(f)
            time.sleep(0.005)


@pytest.fixture
def display(free_tcp_port: int) -> Iterator[OperatorDisplay]:
    d = OperatorDisplay(port=free_tcp_port)
    try:
        yield d
    finally:
        d.close()


def _dismiss_notifications(page: Any) -> None:
    """viser shows a 'Software WebGL rendering detected' toast under --disable-gpu."""
    for button in page.locator(".mantine-Notification-root button").all():
        with contextlib.suppress(Exception):  # the toast may close by itself meanwhile
            button.click(timeout=2000)


def test_display_in_chromium(
    chromium_browser: Any, display: OperatorDisplay, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    host = urlparse(display.url).hostname
    outside: list[str] = []

    def only_local(route: Any) -> None:
        url = route.request.url
        if urlparse(url).scheme in ("data", "blob") or urlparse(url).hostname == host:
            route.continue_()
        else:  # the page must work offline: record and refuse anything else
            outside.append(url)
            route.abort()

    context = chromium_browser.new_context(viewport={"width": 1280, "height": 720})
    feeder = Feeder(display)
    feeder.start()
    try:
        context.route("**/*", only_local)
        page = context.new_page()
        page.goto(display.url)

        # 1) Status ok, payload 300 kg: read and parse the DOM text.
        payload = page.get_by_test_id(TESTIDS["payload"])
        expect(payload).to_have_text(re.compile(r"^Payload: \d+ kg"), timeout=30_000)
        status = page.get_by_test_id(TESTIDS["status"])
        expect(status).to_have_text("Status: OK")
        expect(status).to_have_attribute("data-status", "ok")
        expect(page.get_by_test_id(TESTIDS["fault"])).to_have_text("Sensor fault: none")
        values = parse_readout(page.get_by_test_id(TESTIDS["readout"]).inner_text())
        assert values["payload_kg"] == pytest.approx(300.0, abs=0.5)
        assert values["payload_sigma_kg"] == pytest.approx(12.0, abs=0.5)
        assert isinstance(values["allowable_kg"], float) and values["allowable_kg"] > 0.0
        assert isinstance(values["min_margin_m"], float) and values["min_margin_m"] > 0.0

        # The new client got the default side view: camera on the machine's right (-y),
        # looking along +y, a little from above.
        eye, target = display.default_camera()
        assert eye[1] - target[1] < -0.8 * float(np.linalg.norm(eye - target))
        clients = list(display.server.get_clients().values())
        assert len(clients) == 1
        assert np.allclose(clients[0].camera.look_at, target, atol=1e-3)
        assert np.allclose(clients[0].camera.position, eye, atol=1e-3)

        # 2) At least 20 updates a second reach the browser (count distinct Time values).
        page.evaluate(
            """(sel) => {
                window.__times = new Set();
                const read = () => {
                    const e = document.querySelector(sel);
                    if (e) window.__times.add(e.textContent);
                };
                new MutationObserver(read).observe(document.body,
                    {childList: true, subtree: true, characterData: true});
            }""",
            f'[data-testid="{TESTIDS["time"]}"]',
        )
        window = 3.0
        sent0 = display.updates_sent
        time.sleep(window)
        seen = page.evaluate("() => window.__times.size")
        sent = display.updates_sent - sent0
        assert seen / window >= 20.0, f"{seen} DOM updates in {window} s ({sent} pushed)"

        # 3) Danger: the status line, its attribute and the payload follow.
        feeder.go_danger.set()
        expect(status).to_have_text("Status: DANGER", timeout=10_000)
        expect(status).to_have_attribute("data-status", "danger")
        expect(payload).to_have_text(re.compile(r"^Payload: 1400 kg"))
        assert status.is_visible() and payload.is_visible()

        # 4) Screenshot (look at it: side view, tractor, yellow zone, red COG).
        _dismiss_notifications(page)
        time.sleep(0.5)
        shot = tmp_path / "display.png"
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000
        if os.environ.get("LOADTWIN_SAVE_SCREENSHOT"):
            dest = REPO / "docs" / "img" / "display.png"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, dest)

        # 5) Nothing was fetched from outside 127.0.0.1.
        assert outside == []
    finally:
        feeder.stop.set()
        feeder.join(timeout=5.0)
        context.close()

"""End to end: twin logs replayed as UDP packets into ``serve`` (in-process), read in chromium.

1. A short twin calibration run (empty bucket) calibrates the dynamic estimator; the file is
   loaded the way ``loadtwin serve --calibration`` loads it.
2. The service runs on free ports (UDP in, HTTP display), exactly as ``loadtwin serve`` builds it.
3. A twin log with a known payload (``tuerlinckx2025``, 475 kg) is replayed in real time (the
   ``loadtwin replay`` CLI in a subprocess); the
   payload the page shows (DOM readout, ``data-testid="loadtwin-payload"``) must match the
   truth within twice the estimator's own sigma (shown on the page as ``± σ``).
4. A heavy load (2400 kg: ``loadtwin demo``'s last segment) is filled, carried low and raised
   toward the tipping limit, replayed as a new recording: the status, not DANGER at first,
   turns DANGER (red badge; the COG marker is drawn with the same status).
5. A screenshot is saved (to tmp; to docs/img/e2e.png with ``LOADTWIN_SAVE_SCREENSHOT``).

All twin runs use seed 0: the same machine as built for calibration and use.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest

from loadtwin.commands.demo import heavy_scenario
from loadtwin.commands.serve import Serving, load_estimator, start_service
from loadtwin.display import STATUS_COLORS, TESTIDS, parse_readout
from loadtwin.machine import load_machine
from loadtwin.realtime.link import SourceGate

pytestmark = pytest.mark.browser
DISPLAY_HZ = 10.0  # display pushes/s: readable in a cab, and leaves the CPU to the 1 kHz service

REPO = Path(__file__).resolve().parents[1]
SPEED = 1.0  # replay speed factor: real time (a 1 kHz machine; 2x sheds on a busy 2-core CI)
TRUE_PAYLOAD = 475.0  # [kg] the tuerlinckx2025 scenario's payload
READ_AT = 20.0  # [s] of log time: the estimator's 10 s window is full of loaded samples


@pytest.fixture(scope="module")
def twin_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    pytest.importorskip("mujoco")
    from loadtwin.estimation import make_estimator
    from loadtwin.twin import simulate

    d = tmp_path_factory.mktemp("e2e")
    machine = load_machine()
    cal = simulate("calibration", machine, seed=0, duration=30.0)
    cal_path = make_estimator("dynamic", machine).calibrate(cal.df, 0.0).save(d / "cal.json")
    known = simulate("tuerlinckx2025", machine, seed=0, duration=50.0)
    assert known.df["true_payload_mass"].min() == TRUE_PAYLOAD
    heavy = simulate(heavy_scenario(), machine, seed=0, duration=24.0)
    return {
        "machine": machine,
        "cal": cal_path,
        "known": known.write(d / "known.parquet"),
        "heavy": heavy.write(d / "heavy.parquet"),
        "n_known": len(known.df),
    }


@pytest.fixture
def serving(twin_runs: dict[str, Any], free_tcp_port: int) -> Iterator[Serving]:
    machine = twin_runs["machine"]
    s = start_service(
        machine,
        load_estimator(twin_runs["cal"], machine),
        udp=("127.0.0.1", 0),
        http=("127.0.0.1", free_tcp_port),
        display_rate_hz=DISPLAY_HZ,
    )
    try:
        yield s
    finally:
        s.close()


class Replayer:
    """``loadtwin replay LOG --to HOST:PORT --speed X`` in a subprocess (the real CLI; also keeps
    the sender out of this process, which runs the service, the display and Playwright)."""

    def __init__(self, log: Path, addr: tuple[str, int]) -> None:
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "loadtwin.cli",
                "replay",
                str(log),
                "--to",
                f"{addr[0]}:{addr[1]}",
                "--speed",
                str(SPEED),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.output = ""

    def wait(self, timeout: float) -> int:
        self.output, _ = self.proc.communicate(timeout=timeout)
        return self.proc.returncode

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate(timeout=5.0)


def _dismiss_notifications(page: Any) -> None:
    for button in page.locator(".mantine-Notification-root button").all():
        with contextlib.suppress(Exception):
            button.click(timeout=2000)


def _wait_time(page: Any, t_min: float, timeout_ms: float) -> None:
    """Wait until the page's ``Time: x s`` readout reaches ``t_min``."""
    page.wait_for_function(
        """([sel, tmin]) => {
            const e = document.querySelector(sel);
            const m = e && e.textContent.match(/Time: (-?[0-9.]+) s/);
            return m && parseFloat(m[1]) >= tmin;
        }""",
        arg=[f'[data-testid="{TESTIDS["time"]}"]', t_min],
        polling=100,
        timeout=timeout_ms,
    )


def test_replay_into_serve_in_chromium(
    chromium_browser: Any, serving: Serving, twin_runs: dict[str, Any], tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    t_start = time.monotonic()
    assert serving.url is not None
    host = urlparse(serving.url).hostname
    outside: list[str] = []

    def only_local(route: Any) -> None:
        url = route.request.url
        if urlparse(url).scheme in ("data", "blob") or urlparse(url).hostname == host:
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    context = chromium_browser.new_context(viewport={"width": 1024, "height": 600})
    replayers: list[Replayer] = []
    try:
        context.route("**/*", only_local)
        page = context.new_page()
        page.goto(serving.url)
        status = page.get_by_test_id(TESTIDS["status"])
        expect(status).to_be_visible(timeout=30_000)

        # --- 1) known payload: the page's figure against the truth ---------------------------
        r1 = Replayer(twin_runs["known"], serving.udp_address)
        replayers.append(r1)
        t_replay = time.monotonic()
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
        disp = serving.display
        assert disp is not None
        pushes0 = disp.updates_sent
        _wait_time(page, READ_AT, timeout_ms=(READ_AT / SPEED + 30.0) * 1e3)
        window = time.monotonic() - t_replay
        up = serving.service.last_update
        print(
            f"\n[e2e] page reached t={READ_AT} s after {window:.1f} s (replay: "
            f"{READ_AT / SPEED:.1f} s); service at t={up.result.t if up else None:.2f} s"
        )
        dom_rate = page.evaluate("() => window.__times.size") / window
        print(
            f"[e2e] display: {(disp.updates_sent - pushes0) / window:.1f} pushes/s, "
            f"{dom_rate:.1f} DOM updates/s in the browser"
        )
        # a moment of lag on a busy machine shows unknown (never a stale OK): read once the
        # page shows a current estimate again; status and figures are read in one go (a
        # separate read could take the figures of one update and the status of the next)
        shown = page.wait_for_function(
            """([ssel, rsel]) => {
                const s = document.querySelector(ssel), r = document.querySelector(rsel);
                const st = s && s.getAttribute("data-status");
                return st && st !== "unknown" && r ? [st, r.innerText] : null;
            }""",
            arg=[f'[data-testid="{TESTIDS["status"]}"]', f'[data-testid="{TESTIDS["readout"]}"]'],
            polling=100,
            timeout=20_000,
        ).json_value()
        shown_status, values = shown[0], parse_readout(shown[1])
        payload, sigma = values["payload_kg"], values.get("payload_sigma_kg")
        assert isinstance(payload, float) and isinstance(sigma, float)
        print(
            f"[e2e] t={values['t_s']} s: page shows {payload:.0f} ± {sigma:.0f} kg "
            f"(truth {TRUE_PAYLOAD:.0f} kg), status {shown_status}"
        )
        assert 0.0 < sigma < 300.0
        assert abs(payload - TRUE_PAYLOAD) <= 2.0 * sigma, (payload, sigma)
        assert shown_status in ("ok", "warning")  # 475 kg low in the bucket is not dangerous
        assert isinstance(values["allowable_kg"], float) and values["allowable_kg"] > 1000.0

        assert r1.wait(timeout=60.0) == 0, r1.output
        assert f"sent {twin_runs['n_known']}/{twin_runs['n_known']} packets" in r1.output
        # the new recording comes from a new sender: the service pins it once the first one has
        # been silent for repin_s (a spoofer cannot take over a live stream)
        time.sleep(SourceGate(None, None).repin_s + 0.5)

        # --- 2) heavy load raised toward the tipping limit: DANGER, red ----------------------
        # A new recording (t and seq from 0: the service resyncs, the pipeline starts afresh).
        # The page logs each status it shows with the time shown next to it.
        page.evaluate(
            """([ssel, tsel]) => {
                window.__status = [];
                const read = () => {
                    const s = document.querySelector(ssel), t = document.querySelector(tsel);
                    if (!s || !t) return;
                    const st = s.getAttribute("data-status"), log = window.__status;
                    if (!log.length || log[log.length - 1][0] !== st)
                        log.push([st, t.textContent]);
                };
                new MutationObserver(read).observe(document.body,
                    {childList: true, subtree: true, characterData: true, attributes: true});
            }""",
            [f'[data-testid="{TESTIDS["status"]}"]', f'[data-testid="{TESTIDS["time"]}"]'],
        )
        r2 = Replayer(twin_runs["heavy"], serving.udp_address)
        replayers.append(r2)
        expect(status).to_have_attribute("data-status", "danger", timeout=40_000)
        expect(status).to_have_text("Status: DANGER")
        r, g, b = STATUS_COLORS["danger"]
        expect(status).to_have_css("background-color", f"rgb({r}, {g}, {b})")
        # The COG marker is drawn with the badge's status: the display's last pushed frame and
        # the page agree (read together; a later update may move both on).
        agree = None
        for _ in range(50):
            frame = disp.latest_frame  # what the COG marker was last drawn with
            shown_now = status.get_attribute("data-status")
            if frame is not None and frame.status == shown_now == disp.latest_frame.status:
                agree = frame.status
                break
            time.sleep(0.1)
        assert agree is not None, (frame, shown_now)
        values = parse_readout(page.get_by_test_id(TESTIDS["readout"]).inner_text())
        seen = page.evaluate("() => window.__status")
        print(f"[e2e] heavy part, statuses shown: {seen}")
        print(
            f"[e2e] danger at t={values['t_s']} s: {values['payload_kg']} kg, "
            f"min margin {values['min_margin_m']} m, allowable {values['allowable_kg']} kg"
        )
        # The approach: not danger with the empty bucket / while filling, danger later.
        first_danger = next(i for i, (st, _) in enumerate(seen) if st == "danger")
        assert any(st in ("ok", "warning") for st, _ in seen[:first_danger]), seen
        assert isinstance(values["min_margin_m"], float) and values["min_margin_m"] < 0.15
        assert re.match(r"^Payload: \d+ kg", page.get_by_test_id(TESTIDS["payload"]).inner_text())

        # --- 3) screenshot -------------------------------------------------------------------
        _dismiss_notifications(page)
        time.sleep(0.5)
        shot = tmp_path / "e2e.png"
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000
        if os.environ.get("LOADTWIN_SAVE_SCREENSHOT"):
            dest = REPO / "docs" / "img" / "e2e.png"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, dest)

        c = serving.service.counters()
        assert c.malformed_total == 0 and c.pipeline_errors == 0
        assert outside == []
        print(
            f"[e2e] counters: {c.as_dict()}; display pushes {disp.updates_sent}; "
            f"{time.monotonic() - t_start:.1f} s"
        )
    finally:
        for rp in replayers:
            rp.stop()
        context.close()

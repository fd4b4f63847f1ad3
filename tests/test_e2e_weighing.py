"""End to end, the operator's scale: a truck loaded with five buckets, read in chromium.

The twin's ``truck-loading`` log (five buckets, 3090 kg) is replayed at half speed over UDP
into ``serve`` (in-process, as ``loadtwin serve --target 3200 --tickets DIR``), calibrated on a
30 s empty calibration run of the same machine as built (seed 0). The page is read through
its DOM (a MutationObserver logs every change of the payload, bucket and load lines):

* each bucket weight on the page within 1 % of full scale of its truth;
* the load total within 1 % of the true total, the remaining = target − total;
* after every dump the payload shown under 2 % of full scale from 1 s on, until the next fill;
* if the service shed packets (a stall of the shared CPU past the lag budget, counted), a
  bucket whose window lost too many samples may be flagged ``invalid`` and held as pending
  (not in the total), and the payload may read ``n/a`` after a dump: never the load before it;
* the page's buckets are those of ``loadtwin buckets`` on the same log and calibration;
* "New load" on the page closes the load: its ticket is written (``serve --tickets``).

Weights come from the sensor channels only; ``true_*`` is read only to score. A screenshot
goes to tmp (to ``docs/img/weighing.png`` with ``LOADTWIN_SAVE_SCREENSHOT``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np
import pytest

from loadtwin.commands.serve import load_estimator, start_service
from loadtwin.display import TESTIDS, parse_readout
from loadtwin.machine import load_machine
from loadtwin.realtime.link import LinkConfig

pytestmark = pytest.mark.browser
DISPLAY_HZ = 10.0  # display pushes/s: readable in a cab, and leaves the CPU to the 1 kHz service
# Replay at half speed: the service, the display, Playwright and the browser's software WebGL
# share 2 cores on CI; at full speed the service sheds now and then, and a bucket whose window
# lost samples is flagged (as it should be; tests/test_link_faults.py covers that path).
SPEED = 0.5
# ... and with a lag budget of 0.5 s before the service sheds (default 0.1 s): a stall of the
# shared CPU then delays results (flagged LAGGING) instead of cutting the stream, whose gaps
# make the estimate invalid for its settling time and the bucket flagged `invalid` (the safe
# behaviour, tested on its own in tests/test_link_faults.py; here the scale is under test).
LINK = LinkConfig(lag_s=0.5, max_age_s=1.0)

REPO = Path(__file__).resolve().parents[1]
MACHINE = load_machine()
FS = MACHINE.spec.loader.rated_payload
TARGET = 3200.0  # [kg] above the five buckets' 3090 kg: the load stays open for "New load"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    pytest.importorskip("mujoco")
    from loadtwin.estimation import make_estimator
    from loadtwin.twin import simulate

    d = tmp_path_factory.mktemp("weigh")
    cal = simulate("calibration", MACHINE, seed=0, duration=30.0)
    cal_path = make_estimator("dynamic", MACHINE).calibrate(cal.df, 0.0).save(d / "cal.json")
    truck = simulate("truck-loading", MACHINE, seed=0)
    return {"cal": cal_path, "log": truck.write(d / "truck.parquet"), "df": truck.df, "dir": d}


def _truth(df: Any) -> tuple[list[float], list[tuple[float, float]]]:
    """True bucket masses, and per dump (t_dump, t_next_fill)."""
    t, m = df["t"].to_numpy(), df["true_payload_mass"].to_numpy()
    dumps = t[1:][(m[:-1] > 0) & (m[1:] == 0)]
    fills = t[1:][(m[:-1] == 0) & (m[1:] > 0)]
    masses = [float(m[(t < td) & (m > 0)][-1]) for td in dumps]
    windows = [(float(td), float(next((f for f in fills if f > td), t[-1]))) for td in dumps]
    return masses, windows


def test_truck_loading_on_the_page(
    chromium_browser: Any, runs: dict[str, Any], free_tcp_port: int, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    masses, windows = _truth(runs["df"])
    assert len(masses) == 5
    tickets = tmp_path / "tickets"
    serving = start_service(
        MACHINE,
        load_estimator(runs["cal"], MACHINE),
        udp=("127.0.0.1", 0),
        http=("127.0.0.1", free_tcp_port),
        tickets=tickets,
        target_kg=TARGET,
        link=LINK,
        display_rate_hz=DISPLAY_HZ,
    )
    replay = None
    context = chromium_browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        assert serving.url is not None
        host = urlparse(serving.url).hostname
        context.route(
            "**/*",
            lambda r: (
                r.continue_()
                if urlparse(r.request.url).scheme in ("data", "blob")
                or urlparse(r.request.url).hostname == host
                else r.abort()
            ),
        )
        page = context.new_page()
        page.goto(serving.url)
        expect(page.get_by_test_id(TESTIDS["status"])).to_be_visible(timeout=30_000)
        page.evaluate(
            """(sel) => {
                window.__log = [];
                const read = () => {
                    const e = document.querySelector(sel);
                    if (!e) return;
                    const txt = e.innerText, log = window.__log;
                    if (!log.length || log[log.length - 1] !== txt) log.push(txt);
                };
                new MutationObserver(read).observe(document.body,
                    {childList: true, subtree: true, characterData: true});
            }""",
            f'[data-testid="{TESTIDS["readout"]}"]',
        )
        replay = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "loadtwin.cli",
                "replay",
                str(runs["log"]),
                "--to",
                f"{serving.udp_address[0]}:{serving.udp_address[1]}",
                "--speed",
                str(SPEED),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        out, _ = replay.communicate(timeout=float(runs["df"]["t"].iloc[-1]) / SPEED + 90.0)
        assert replay.returncode == 0, out
        t_end = float(runs["df"]["t"].iloc[-1])
        page.wait_for_function(
            """([sel, tmin]) => {
                const e = document.querySelector(sel);
                const m = e && e.textContent.match(/Time: (-?[0-9.]+) s/);
                return m && parseFloat(m[1]) >= tmin;
            }""",
            arg=[f'[data-testid="{TESTIDS["time"]}"]', t_end - 1.0],
            polling=200,
            timeout=30_000,
        )
        time.sleep(0.5)
        final = parse_readout(page.get_by_test_id(TESTIDS["readout"]).inner_text())
        log = [parse_readout(x) for x in page.evaluate("() => window.__log")]

        # --- buckets and the load, as the page shows them --------------------------------
        page_buckets = final["buckets"]
        served = [(b.index, round(b.weight_kg), b.flags) for b in serving.pipeline.buckets.buckets]
        c = serving.service.counters()
        print(f"\n[weigh] service buckets {served}; shed {c.shed}, lost {c.lost}")
        assert isinstance(page_buckets, list) and len(page_buckets) == 5, final
        errs = [kg - m for (_, kg, _), m in zip(page_buckets, masses, strict=True)]
        # a service that shed packets (the shared CPU stalled past the lag budget) weighed a
        # stream with gaps: a bucket whose window lost too many samples is flagged `invalid`
        # and held as pending, out of the total (the safe behaviour); nothing else may differ
        gaps = c.shed > 0 or c.lost > 0
        flagged = [i for i, _, flags in page_buckets if flags]
        assert all(flags == ("invalid",) for _, _, flags in page_buckets if flags), page_buckets
        assert gaps or not flagged, page_buckets
        clean = [m for (i, _, _), m in zip(page_buckets, masses, strict=True) if i not in flagged]
        pending = sum(kg for i, kg, _ in page_buckets if i in flagged)
        assert abs(float(final["pending_kg"]) - pending) <= 1.0, final  # type: ignore[arg-type]
        total, true_total = float(final["load_total_kg"]), sum(clean)  # type: ignore[arg-type]
        print(
            f"\n[weigh] page buckets {[(i, kg) for i, kg, _ in page_buckets]} vs truth {masses}"
            f"; errors {errs} kg (1 % FS = {0.01 * FS:.0f} kg); total {total:.0f} of "
            f"{TARGET:.0f} kg, remaining {final['remaining_kg']}; true total {true_total:.0f}"
        )
        assert all(abs(e) <= 0.01 * FS for e in errs), errs
        assert abs(total - true_total) <= 0.01 * true_total
        assert abs(float(final["remaining_kg"]) - (TARGET - total)) <= 1.0  # type: ignore[arg-type]
        assert final["target_kg"] == TARGET

        # --- after every dump: the payload shown falls to the empty reading within 1 s ---
        # (or reads n/a while a gap in the stream leaves the scale without a valid estimate:
        # never the load before the dump)
        per_dump = []
        for td, tn in windows:
            seen = [
                float(v["payload_kg"])  # type: ignore[arg-type]
                for v in log
                if isinstance(v.get("t_s"), float) and td + 1.0 <= v["t_s"] < tn - 0.0
                if isinstance(v.get("payload_kg"), float)
            ]
            assert seen, f"no page update between {td + 1:.1f} and {tn:.1f} s"
            known = [abs(x) for x in seen if math.isfinite(x)]
            per_dump.append((len(seen), len(seen) - len(known), max(known, default=math.nan)))
        print(f"[weigh] after each dump (updates, n/a, max |payload| kg): {per_dump}")
        assert all(not (mx >= 0.02 * FS) for _, _, mx in per_dump), per_dump
        assert gaps or all(na == 0 for _, na, _ in per_dump), per_dump

        # --- the same buckets as loadtwin buckets on the same log --------------------------
        cli = subprocess.run(
            [
                sys.executable,
                "-m",
                "loadtwin.cli",
                "buckets",
                str(runs["log"]),
                "--calibration",
                str(runs["cal"]),
                "--target",
                str(TARGET),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        doc = json.loads(cli.stdout)
        cli_kg = [b["weight_kg"] for b in doc["buckets"]]
        assert len(cli_kg) == len(page_buckets)
        # the same input, the same weights (the page shows whole kg); a service that shed
        # packets under the shared CPU (counted above) weighed a stream with gaps, not the
        # log: then the weights agree within the scale's accuracy (1 % FS), not to the kg
        # (seen once in a clean-clone CI run: 32 packets shed, bucket 4 at 697 against 702 kg)
        atol = 1.0 if c.shed == 0 and c.lost == 0 else 0.01 * FS
        assert np.allclose(cli_kg, [kg for _, kg, _ in page_buckets], atol=atol), (cli_kg, atol)

        # --- screenshot, then "New load": the ticket ---------------------------------------
        for button in page.locator(".mantine-Notification-root button").all():
            button.click(timeout=2000)
        time.sleep(0.5)
        shot = tmp_path / "weighing.png"
        page.screenshot(path=str(shot))
        if os.environ.get("LOADTWIN_SAVE_SCREENSHOT"):
            dest = REPO / "docs" / "img" / "weighing.png"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, dest)
        page.get_by_role("button", name="New load").click()
        expect(page.get_by_test_id("loadtwin-control")).to_contain_text(
            "load 1 closed", timeout=10_000
        )
        expect(page.get_by_test_id(TESTIDS["load"])).to_contain_text("Load 2: 0 kg")
    finally:
        if replay is not None and replay.poll() is None:
            replay.kill()
        context.close()
        serving.close()
    ticket = json.loads((tickets / "ticket-0001.json").read_text())
    assert ticket["buckets"] == [i for i in (1, 2, 3, 4, 5) if i not in flagged]
    assert ticket["pending"] == flagged
    assert abs(ticket["total_kg"] - total) <= 1.0

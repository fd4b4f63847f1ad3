"""What the page shows for the link: the link line (lagging, age, counters) and the banner for
stuck, lag and recorder faults, from a real Service update (no browser)."""

from __future__ import annotations

from loadtwin.display.adapter import frame_from_update
from loadtwin.display.readout import readout_lines, status_html
from loadtwin.machine import load_machine
from loadtwin.realtime.link import LinkConfig
from loadtwin.realtime.packets import Fault, encode_sensor
from loadtwin.realtime.service import Service
from realtime_helpers import DummyPipeline, plausible_samples

MACHINE = load_machine()
VALS = plausible_samples(10, seed=1)


def test_page_shows_lag_and_counters() -> None:
    svc = Service(DummyPipeline(), link=LinkConfig())
    svc.handle(encode_sensor(0, 0.0, VALS[0]), 0.0, now=0.0)
    svc.handle(encode_sensor(1, 0.001, VALS[1]), 0.001, now=0.3)  # processed 0.3 s late
    up = svc.last_update
    assert up is not None and Fault.LAG in up.result.faults and up.result.lagging
    frame = frame_from_update(MACHINE, up)
    assert frame is not None and frame.status == "unknown" and frame.sensor_fault
    lines = readout_lines(frame)
    link = next(x for x in lines if x.startswith("Link: "))
    assert "LAGGING" in link and "age 299 ms" in link and "received 2" in link
    assert "service lagging" in status_html(frame)


def test_late_danger_stays_danger() -> None:
    """Late data is never shown as ok, but late news of a tipping risk is not hidden either."""
    for pipeline_status, shown in (("danger", "danger"), ("warning", "unknown"), ("ok", "unknown")):
        svc = Service(DummyPipeline(status=pipeline_status), link=LinkConfig())
        svc.handle(encode_sensor(0, 0.0, VALS[0]), 0.0, now=0.0)
        svc.handle(encode_sensor(1, 0.001, VALS[1]), 0.001, now=0.3)  # processed 0.3 s late
        up = svc.last_update
        assert up is not None and Fault.LAG in up.result.faults
        frame = frame_from_update(MACHINE, up)
        assert frame is not None and frame.status == shown, pipeline_status


def test_page_shows_recorder_stopped() -> None:
    svc = Service(DummyPipeline())
    svc.recorder_failed = True
    svc.handle(encode_sensor(0, 0.0, VALS[0]), 0.0)
    up = svc.last_update
    assert up is not None
    frame = frame_from_update(MACHINE, up)
    assert frame is not None and "recording stopped" in status_html(frame)
    assert "Link: ok, age 0 ms" in "\n".join(readout_lines(frame))

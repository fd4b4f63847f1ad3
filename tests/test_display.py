"""Operator display (viser) without a browser: binding, throttling, colours, text."""

from __future__ import annotations

import errno
import math
import socket
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from loadtwin.display import (
    STATUS_COLORS,
    DisplayFrame,
    DisplayGeometry,
    OperatorDisplay,
    parse_readout,
    readout_lines,
    status_color,
)
from loadtwin.display.frame import WeighView
from loadtwin.display.readout import numbers_html, status_html
from loadtwin.display.sample_frames import demo_frame


@pytest.fixture
def display(free_tcp_port: int) -> Iterator[OperatorDisplay]:
    d = OperatorDisplay(port=free_tcp_port)
    try:
        yield d
    finally:
        d.close()


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of LISTEN sockets on `port`."""
    out = []
    for name in ("tcp", "tcp6"):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            addr, hexport = fields[1].rsplit(":", 1)
            if int(hexport, 16) == port and fields[3] == "0A":
                out.append(f"{name}:{addr}")
    return out


# ----------------------------------------------------------------------------- binding
def test_binds_loopback_only(display: OperatorDisplay, free_tcp_port: int) -> None:
    assert display.host == "127.0.0.1"
    assert display.port == free_tcp_port
    assert display.url == f"http://127.0.0.1:{free_tcp_port}/"
    if sys.platform.startswith("linux"):
        # The only listening socket on the port is 127.0.0.1 (0100007F), not 0.0.0.0 / ::.
        assert _listening(display.port) == ["tcp:0100007F"]
        # Another loopback address reaches a 0.0.0.0 socket, but not one on 127.0.0.1.
        with socket.socket() as s:
            s.settimeout(2.0)
            assert s.connect_ex(("127.0.0.2", display.port)) == errno.ECONNREFUSED
    with urllib.request.urlopen(display.url, timeout=10) as r:
        assert r.status == 200
        assert b"<html" in r.read().lower()


def test_close_frees_port_and_is_idempotent(free_tcp_port: int) -> None:
    d = OperatorDisplay(port=free_tcp_port)
    d.update(demo_frame())
    assert d.wait_idle(5.0)
    d.close()
    d.close()
    d.update(demo_frame())  # after close: ignored, no error
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", free_tcp_port))


def test_port_zero_picks_a_free_port() -> None:
    with OperatorDisplay(port=0) as d:
        assert d.port > 0


def test_bad_rate_rejected() -> None:
    with pytest.raises(ValueError, match="max_rate_hz"):
        OperatorDisplay(port=0, max_rate_hz=0.0)


# --------------------------------------------------------------------------- throttling
def _feed(d: OperatorDisplay, seconds: float, hz: float = 1000.0) -> int:
    n = 0
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        d.update(demo_frame(t=t, payload_kg=300.0 + n % 100))
        n += 1
        time.sleep(1.0 / hz)
    return n


def test_throttles_to_max_rate_and_keeps_latest(free_tcp_port: int) -> None:
    with OperatorDisplay(port=free_tcp_port, max_rate_hz=20.0) as d:
        n = _feed(d, 1.5)
        assert d.wait_idle(5.0)
        assert d.frames_received == n
        # 20 Hz for 1.5 s: at most 30 pushes (+1 for the first, immediate one, +2 for the
        # clock's granularity); a loaded machine pushes fewer (the rate is a ceiling, not a
        # speed figure: docs/performance.md measures the display's throughput)
        assert 2 <= d.updates_sent <= 33, d.updates_sent
        assert d.updates_sent < n / 5  # intermediate frames were dropped
        # The last frame offered is the one on screen.
        last = demo_frame(t=123.0, payload_kg=777.0)
        d.update(last)
        assert d.wait_idle(5.0)
        assert d.latest_frame is last
        assert d.push_errors == 0


def test_default_rate_is_capped_at_30_hz(display: OperatorDisplay) -> None:
    assert display.max_rate_hz == 30.0
    _feed(display, 2.0)
    display.wait_idle(5.0)
    assert 2 <= display.updates_sent <= 2.0 * 30.0 + 2, display.updates_sent


def test_update_rejects_non_frames(display: OperatorDisplay) -> None:
    with pytest.raises(TypeError):
        display.update({"status": "ok"})  # type: ignore[arg-type]


# ---------------------------------------------------------------------- status colours
def test_status_colour_mapping() -> None:
    assert status_color("ok") == STATUS_COLORS["ok"]
    r, g, b = status_color("ok")
    assert g > r and g > b  # green
    r, g, b = status_color("warning")
    assert r > 200 and 100 < g < 220 and b < 60  # amber
    r, g, b = status_color("danger")
    assert r > 180 and g < 80 and b < 80  # red
    r, g, b = status_color("unknown")
    assert r == g == b  # grey
    with pytest.raises(ValueError):
        status_color("fine")


@pytest.mark.parametrize("status", ["ok", "warning", "danger", "unknown"])
def test_marker_colour_follows_status(display: OperatorDisplay, status: str) -> None:
    display.update(demo_frame(status=status))
    assert display.wait_idle(5.0)
    expected = np.array(STATUS_COLORS[status])
    assert np.array_equal(np.asarray(display._cog.color), expected)
    assert np.array_equal(np.asarray(display._cog_foot.color), expected)
    assert np.array_equal(np.asarray(display._cog_line.colors).reshape(-1, 3)[0], expected)


# --------------------------------------------------------------------------- the frame
def test_frame_validation() -> None:
    good = demo_frame()
    with pytest.raises(ValueError, match="status"):
        demo_frame(status="fine")
    with pytest.raises(ValueError, match="chassis_rotation"):
        DisplayFrame(**{**_fields(good), "chassis_rotation": 2.0 * np.eye(3)})
    with pytest.raises(ValueError, match="chassis_rotation"):
        DisplayFrame(**{**_fields(good), "chassis_rotation": np.diag([1.0, 1.0, -1.0])})
    with pytest.raises(ValueError, match="wheel_centers"):
        DisplayFrame(**{**_fields(good), "wheel_centers": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="support_polygon"):
        DisplayFrame(**{**_fields(good), "support_polygon": np.zeros((4, 2))})


def test_frame_copies_arrays() -> None:
    cog = np.array([1.0, 0.0, 1.0])
    f = DisplayFrame(**{**_fields(demo_frame()), "cog": cog})
    cog[0] = 99.0
    assert f.cog[0] == 1.0


def _fields(f: DisplayFrame) -> dict[str, object]:
    from dataclasses import fields

    return {fl.name: getattr(f, fl.name) for fl in fields(f)}


def test_odd_frames_do_not_break_the_display(display: OperatorDisplay) -> None:
    base = _fields(demo_frame())
    frames = [
        DisplayFrame(**{**base, "cog": np.full(3, np.nan), "status": "unknown"}),
        DisplayFrame(**{**base, "support_polygon": np.zeros((0, 3))}),
        DisplayFrame(**{**base, "support_polygon": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]])}),
        DisplayFrame(**{**base, "payload_mvrms": math.nan, "allowable_kg": math.inf}),
        demo_frame(),
    ]
    for f in frames:
        display.update(f)
        assert display.wait_idle(5.0)
    assert display.push_errors == 0
    assert display.updates_sent == len(frames)
    assert display._cog.visible


def test_custom_geometry(free_tcp_port: int) -> None:
    g = DisplayGeometry(arm_spacing=0.0, implement_width=2.4, view_distance=12.0)
    with OperatorDisplay(port=free_tcp_port, geometry=g) as d:
        assert len(d._arms) == 1
        d.update(demo_frame())
        assert d.wait_idle(5.0)
        assert d.push_errors == 0
    with pytest.raises(ValueError, match="cab_size"):
        DisplayGeometry(cab_size=(1.0, 0.0, 1.0))


# -------------------------------------------------------------------------- the numbers
def test_readout_text_and_parse_round_trip() -> None:
    f = demo_frame(payload_kg=474.4, status="danger")
    lines = readout_lines(f)
    assert lines[0] == "Status: DANGER"
    assert lines[1] == "Sensor fault: none"
    assert lines[2] == "Payload: 474 kg ± 12 kg"
    assert any(line.startswith("Min margin: ") and line.endswith(" m") for line in lines)
    v = parse_readout("\n".join(lines))
    assert v["status"] == "danger"
    assert v["sensor_fault"] is False
    assert v["payload_kg"] == 474.0
    assert v["payload_sigma_kg"] == 12.0
    assert v["allowable_kg"] == pytest.approx(round(f.allowable_kg), abs=0.5)
    assert v["min_margin_m"] == pytest.approx(f.min_margin, abs=5e-4)
    margins = v["margins_m"]
    assert isinstance(margins, dict)
    assert set(margins) == {"front", "rear", "left", "right"}


def test_the_scales_payload_is_unknown_not_the_10_s_window() -> None:
    """With a scale (a bucket detector) the Payload line is the scale's: while it has no
    valid estimate (NaN) it reads ``n/a``, not the estimator's 10 s window, which after a dump
    may still hold the load before it; without a scale the window is the payload."""
    base = _fields(demo_frame(payload_kg=440.0))
    scale = DisplayFrame(**{**base, "payload_shown": math.nan, "weighing": WeighView("dumping")})
    assert "Payload: n/a" in readout_lines(scale)
    assert "Payload: 440 kg ± 12 kg" in readout_lines(DisplayFrame(**{**base, "weighing": None}))
    shown = DisplayFrame(
        **{**base, "payload_shown": 3.0, "payload_shown_sigma": 9.0, "weighing": WeighView()}
    )
    assert "Payload: 3 kg ± 9 kg" in readout_lines(shown)


def test_readout_not_finite_and_fault() -> None:
    base = _fields(demo_frame())
    f = DisplayFrame(
        **{
            **base,
            "payload_mvrms": math.nan,
            "status": "unknown",
            "sensor_fault": True,
            "fault_text": "arm <cap>\npressure & stuck",
        }
    )
    lines = readout_lines(f)
    assert "Payload: n/a" in lines
    assert "Sensor fault: arm <cap> pressure & stuck" in lines
    v = parse_readout("\n".join(lines))
    assert math.isnan(v["payload_kg"])  # type: ignore[arg-type]
    assert v["sensor_fault"] is True
    html = status_html(f) + numbers_html(f)
    assert "<cap>" not in html and "&lt;cap&gt;" in html  # escaped: no markup injection
    assert 'role="alert"' in html and 'data-fault="true"' in html

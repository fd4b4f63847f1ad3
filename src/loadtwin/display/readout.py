"""The numbers the operator reads, as plain text lines and as the HTML put in the GUI panel.

This is the display's unit edge: kg and m with fixed decimals. Each line has the form
``Key: value unit`` so that tests, the end-to-end replay check and screen readers can read
the DOM without decoding the 3D canvas::

    Status: DANGER
    Sensor fault: none
    Payload: 474 kg ± 12 kg
    Bucket: loaded, steady (hold)
    Load 1: 1402 kg of 3000 kg, remaining 1598 kg, pending 0 kg
    Buckets: #1 622 kg, #2 780 kg, #3 540 kg (check: unsettled)
    Payload (instant): 480 kg
    Allowable: 1203 kg
    Allowable from: 612 kg (the larger of the instant and the 10 s window, + 2σ)
    Min margin: 0.412 m
    Margin front: 0.412 m
    Time: 12.34 s

A value that is not finite is written ``n/a``.

In the page every line is an element with a ``data-testid`` attribute (see `TESTIDS`), so
Playwright can use ``page.get_by_test_id("loadtwin-status")`` and friends; `parse_readout`
turns the text back into numbers.
"""

from __future__ import annotations

import html
import math
import re
from typing import Final

from .frame import STATUS_COLORS, DisplayFrame

#: data-testid of each element in the GUI panel.
TESTIDS: Final[dict[str, str]] = {
    "status": "loadtwin-status",
    "fault": "loadtwin-fault",
    "readout": "loadtwin-readout",
    "payload": "loadtwin-payload",
    "payload_instant": "loadtwin-payload-instant",
    "bucket": "loadtwin-bucket",
    "load": "loadtwin-load",
    "load_bar": "loadtwin-load-bar",
    "buckets": "loadtwin-buckets",
    "allowable_from": "loadtwin-allowable-from",
    "allowable": "loadtwin-allowable",
    "min_margin": "loadtwin-min-margin",
    "margin": "loadtwin-margin",  # one per edge, with data-edge="<name>"
    "time": "loadtwin-time",
}


def _kg(x: float) -> str:
    return f"{x:.0f} kg" if math.isfinite(x) else "n/a"


def _m(x: float) -> str:
    return f"{x:.3f} m" if math.isfinite(x) else "n/a"


def status_line(frame: DisplayFrame) -> str:
    return f"Status: {frame.status.upper()}"


def fault_line(frame: DisplayFrame) -> str:
    if not frame.sensor_fault:
        return "Sensor fault: none"
    text = " ".join(frame.fault_text.split()) or "unspecified"
    return f"Sensor fault: {text}"


def payload_line(frame: DisplayFrame) -> str:
    """The operator's payload: the scale's (restarted at every fill and dump; ``n/a`` while
    it has no valid estimate) when there is one, else the estimator's 10 s window."""
    m, sd = shown_payload(frame)
    line = f"Payload: {_kg(m)}"
    if math.isfinite(m) and math.isfinite(sd):
        line += f" ± {sd:.0f} kg"
    return line


def shown_payload(frame: DisplayFrame) -> tuple[float, float]:
    """The payload the operator reads and its sigma [kg]: the scale's when the frame has one
    (NaN, shown ``n/a``, while the scale has no valid estimate: not the 10 s window, which
    may still hold the load before a dump), else ``payload_mvrms``."""
    if frame.weighing is not None or math.isfinite(frame.payload_shown):
        return frame.payload_shown, frame.payload_shown_sigma
    return frame.payload_mvrms, frame.payload_sigma


def weigh_lines(frame: DisplayFrame) -> list[str]:
    """Bucket, load and last-bucket lines ([] without a scale)."""
    w = frame.weighing
    if w is None:
        return []
    state = w.state + (", steady" if w.steady else "")
    if w.method and w.state != "empty":
        state += f" ({w.method})"
    load = f"Load {w.load_number}: {_kg(w.total_kg)}"
    if math.isfinite(w.target_kg):
        load += f" of {_kg(w.target_kg)}, remaining {_kg(w.remaining_kg)}"
    load += f", pending {_kg(w.pending_kg)}"
    items = []
    for i, kg, flags in w.last_buckets:
        items.append(f"#{i} {_kg(kg)}" + (f" (check: {'/'.join(flags)})" if flags else ""))
    return [f"Bucket: {state}", load, "Buckets: " + (", ".join(items) or "none")]


def allowable_from_line(frame: DisplayFrame) -> str:
    w = frame.weighing
    if w is None or not w.payload_rule:
        return ""
    return f"Allowable from: {_kg(w.payload_used_kg)} ({w.payload_rule})"


def readout_lines(frame: DisplayFrame) -> list[str]:
    """All text lines of the panel, in display order."""
    lines = [
        status_line(frame),
        fault_line(frame),
        payload_line(frame),
        *weigh_lines(frame),
        f"Payload (instant): {_kg(frame.payload_mass)}",
        f"Allowable: {_kg(frame.allowable_kg)}",
    ]
    if allowable_from_line(frame):
        lines.append(allowable_from_line(frame))
    lines += [f"Min margin: {_m(frame.min_margin)}"]
    lines += [f"Margin {edge}: {_m(v)}" for edge, v in frame.margins.items()]
    lines.append(f"Time: {frame.t:.2f} s" if math.isfinite(frame.t) else "Time: n/a")
    if frame.link_text:
        lines.append(f"Link: {frame.link_text}")
    return lines


# --------------------------------------------------------------------------------------- HTML
_BASE = "font-family: system-ui, sans-serif; line-height: 1.35;"


def status_html(frame: DisplayFrame) -> str:
    """Status badge and the sensor-fault banner (changes rarely: a live region)."""
    r, g, b = STATUS_COLORS[frame.status]
    fg = "#000" if frame.status == "warning" else "#fff"
    status = (
        f'<div data-testid="{TESTIDS["status"]}" data-status="{frame.status}" role="status" '
        f'aria-live="polite" style="{_BASE} background: rgb({r},{g},{b}); color: {fg}; '
        "font-size: 1.35em; font-weight: 700; text-align: center; padding: 0.35em 0.5em; "
        f'border-radius: 6px; margin-bottom: 0.4em;">{html.escape(status_line(frame))}</div>'
    )
    text = html.escape(fault_line(frame))
    if frame.sensor_fault:
        fault = (
            f'<div data-testid="{TESTIDS["fault"]}" data-fault="true" role="alert" '
            f'style="{_BASE} background: #b00000; color: #fff; font-size: 1.15em; '
            "font-weight: 700; padding: 0.45em 0.5em; border: 3px solid #ffd000; "
            f'border-radius: 6px; margin-bottom: 0.4em;">&#9888; {text}</div>'
        )
    else:
        fault = (
            f'<div data-testid="{TESTIDS["fault"]}" data-fault="false" '
            f'style="{_BASE} color: #666; font-size: 0.9em; margin-bottom: 0.2em;">{text}</div>'
        )
    return status + fault


def numbers_html(frame: DisplayFrame) -> str:
    """The numbers, one ``<li>`` per line, each with a data-testid."""

    def li(testid: str, text: str, extra: str = "", attrs: str = "", style: str = "") -> str:
        return (
            f'<li data-testid="{testid}"{attrs} style="margin: 0.1em 0;{style}">'
            f"{html.escape(text)}{extra}</li>"
        )

    big = " font-weight: 700; font-size: 1.2em;"

    hint = ' <span style="color:#777; font-size:0.85em;">(remaining before tip-over)</span>'
    items = [
        li(TESTIDS["payload"], payload_line(frame), style=" font-weight: 800; font-size: 2em;")
    ]
    wl = weigh_lines(frame)
    if wl and frame.weighing is not None:
        w = frame.weighing
        color = "#1e8c3c" if w.steady else "#999"
        items.append(
            li(TESTIDS["bucket"], wl[0], attrs=f' data-state="{w.state}"', style=f" color:{color};")
        )
        bar = ""
        if math.isfinite(w.target_kg) and w.target_kg > 0:
            frac = max(0.0, min(1.0, w.total_kg / w.target_kg))
            over = w.total_kg > w.target_kg
            bar = (
                f'<div data-testid="{TESTIDS["load_bar"]}" role="progressbar" '
                f'aria-valuemin="0" aria-valuemax="{w.target_kg:.0f}" '
                f'aria-valuenow="{w.total_kg:.0f}" style="height: 0.7em; background: #ddd; '
                'border-radius: 4px; margin-top: 0.15em;"><div style="height: 100%; '
                f"width: {frac * 100:.1f}%; background: {'#dc1e1e' if over else '#1e8c3c'}; "
                'border-radius: 4px;"></div></div>'
            )
        items.append(li(TESTIDS["load"], wl[1], extra=bar, style=big))
        items.append(li(TESTIDS["buckets"], wl[2]))
    items += [
        li(TESTIDS["payload_instant"], f"Payload (instant): {_kg(frame.payload_mass)}"),
        li(TESTIDS["allowable"], f"Allowable: {_kg(frame.allowable_kg)}", extra=hint, style=big),
    ]
    if allowable_from_line(frame):
        items.append(li(TESTIDS["allowable_from"], allowable_from_line(frame)))
    items.append(li(TESTIDS["min_margin"], f"Min margin: {_m(frame.min_margin)}"))
    for edge, v in frame.margins.items():
        items.append(
            li(
                TESTIDS["margin"],
                f"Margin {edge}: {_m(v)}",
                attrs=f' data-edge="{html.escape(edge, quote=True)}"',
            )
        )
    t = f"Time: {frame.t:.2f} s" if math.isfinite(frame.t) else "Time: n/a"
    items.append(li(TESTIDS["time"], t))
    return (
        f'<ul data-testid="{TESTIDS["readout"]}" style="{_BASE} list-style: none; '
        'padding: 0; margin: 0; font-size: 1.05em; font-variant-numeric: tabular-nums;">'
        + "".join(items)
        + "</ul>"
    )


# ------------------------------------------------------------------------------------ parsing
_LINE = re.compile(r"^\s*(?P<key>[^:\n]+?):\s*(?P<value>.*?)\s*$")
_NUM = r"(-?\d+(?:\.\d+)?|n/a)"


def _num(s: str) -> float:
    return math.nan if s == "n/a" else float(s)


def parse_readout(text: str) -> dict[str, object]:
    """Parse panel text (e.g. the DOM's ``textContent`` joined by newlines) back to values.

    Returns a dict with keys among: ``status`` (lower case), ``sensor_fault`` (bool),
    ``fault_text``, ``payload_kg``, ``payload_sigma_kg``, ``payload_instant_kg``,
    ``allowable_kg``, ``allowable_from_kg``, ``min_margin_m``, ``margins_m`` (dict), ``t_s``,
    ``bucket_state``, ``bucket_steady`` (bool), ``load_number``, ``load_total_kg``,
    ``target_kg``, ``remaining_kg``, ``pending_kg``, ``buckets`` (list of
    ``(index, kg, flags)``). Lines that do not match are ignored. Numbers are floats (NaN for
    ``n/a``).
    """
    out: dict[str, object] = {}
    margins: dict[str, float] = {}
    for raw in text.splitlines():
        m = _LINE.match(raw.replace("\u26a0", "").strip())
        if not m:
            continue
        key, value = m.group("key").strip(), m.group("value")
        if key == "Status":
            out["status"] = value.lower()
        elif key == "Bucket":
            out["bucket_state"] = value.split(",")[0].split(" ")[0]
            out["bucket_steady"] = "steady" in value
        elif key.startswith("Load "):
            lm = re.match(
                rf"{_NUM} kg(?: of {_NUM}(?: kg)?, remaining {_NUM}(?: kg)?)?, pending {_NUM}",
                value,
            )
            if lm:
                out["load_number"] = int(key[5:])
                out["load_total_kg"] = _num(lm.group(1))
                out["target_kg"] = _num(lm.group(2)) if lm.group(2) else math.nan
                out["remaining_kg"] = _num(lm.group(3)) if lm.group(3) else math.nan
                out["pending_kg"] = _num(lm.group(4))
        elif key == "Buckets":
            out["buckets"] = [
                (int(b[0]), _num(b[1]), tuple(b[2].split("/")) if b[2] else ())
                for b in re.findall(rf"#(\d+) {_NUM}(?: kg)?(?: \(check: ([a-z_/]+)\))?", value)
            ]
        elif key == "Allowable from":
            am = re.match(_NUM, value)
            if am:
                out["allowable_from_kg"] = _num(am.group(1))
        elif key == "Sensor fault":
            out["sensor_fault"] = value != "none"
            out["fault_text"] = "" if value == "none" else value
        elif key == "Payload":
            pm = re.match(rf"{_NUM}(?: kg)?(?: ± {_NUM} kg)?", value)
            if pm:
                out["payload_kg"] = _num(pm.group(1))
                if pm.group(2) is not None:
                    out["payload_sigma_kg"] = _num(pm.group(2))
        elif key in ("Payload (instant)", "Allowable", "Min margin", "Time") or key.startswith(
            "Margin "
        ):
            nm = re.match(_NUM, value)
            if not nm:
                continue
            v = _num(nm.group(1))
            if key == "Payload (instant)":
                out["payload_instant_kg"] = v
            elif key == "Allowable":
                out["allowable_kg"] = v
            elif key == "Min margin":
                out["min_margin_m"] = v
            elif key == "Time":
                out["t_s"] = v
            else:
                margins[key[len("Margin ") :]] = v
    if margins:
        out["margins_m"] = margins
    return out

"""Tables of a benchmark result (Markdown, generated from the JSON document) and the README
section between ``<!-- bench:start -->`` and ``<!-- bench:end -->``."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from loadtwin.files import write_text_atomic
from loadtwin.studies.bench.machine import machine_line


def jsonable(x: Any) -> Any:
    """Plain JSON types; NaN and ±inf become None (strict JSON), NumPy scalars Python ones."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, str | bytes):
        try:
            x = x.item()
        except (TypeError, ValueError):
            return str(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(doc: dict[str, Any], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(doc), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(p)
    return p


def read_json(path: str | Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(Path(path).read_text(encoding="utf-8"))
    return doc


# --- formatting -------------------------------------------------------------------------------
def _num(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, spec)


def _rate(v: Any) -> str:
    if v is None:
        return "—"
    v = float(v)
    if v >= 1e6:
        return f"{v / 1e6:.2f} M"
    if v >= 1e3:
        return f"{v / 1e3:.0f} k"
    return f"{v:.0f}"


def _loglen(samples: int) -> str:
    h = samples / 3.6e6
    return f"{h:g} h" if h >= 0.5 else f"{samples / 1e3:g} s"


def _goal_cell(g: dict[str, Any] | None) -> str:
    if not g:
        return ""
    if g.get("met") is None:
        return f"{g['text']}: not measured at this size"
    if g["met"]:
        return f"{g['text']}: met"
    return f"{g['text']}: **missed** ({g['miss']})"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def summary_rows(doc: dict[str, Any]) -> list[list[str]]:
    """The headline table's rows: measure, result, same-run baseline, ratio, goal."""
    g = doc.get("goals", {})
    rows: list[list[str]] = []
    tw = doc.get("sections", {}).get("twin")
    if tw:
        rows.append(
            [
                "twin real-time factor, 1 ms step (CPU time; wall clock)",
                f"{_num(tw['rtf_cpu'], '.1f')}× (wall {_num(tw['rtf_wall'], '.1f')}×)",
                "real time 1× (the paper's Simscape run)",
                f"{_num(tw['ratio'], '.1f')}×",
                _goal_cell(g.get("twin_rtf")),
            ]
        )
    ba = doc.get("sections", {}).get("batch")
    if ba:
        span = _loglen(int(ba["samples"]))
        for name, r in ba["per_method"].items():
            rows.append(
                [
                    f"batch `{name}`, {span} log at 1 kHz [samples/s, CPU time]",
                    _rate(r["samples_per_s"]),
                    f"its streaming `update` loop {_rate(r['stream_samples_per_s'])}",
                    f"{_num(r['ratio_vs_stream'], '.0f')}×",
                    _goal_cell(g.get("batch_dynamic")) if name == "dynamic" else "",
                ]
            )
        peak = max(ba["per_method"].items(), key=lambda kv: kv[1]["peak_rss_mb"])
        rows.append(
            [
                f"peak memory, {span} log (largest: `{peak[0]}`) [MB]",
                f"{peak[1]['peak_rss_mb']:.0f}",
                f"the log in memory {peak[1]['log_mb']:.0f} MB",
                f"{_num(peak[1]['peak_over_log'], '.1f')}×",
                _goal_cell(g.get("peak_rss")),
            ]
        )
    st = doc.get("sections", {}).get("stream")
    if st:
        rows.append(
            [
                "streaming pipeline `AssessmentPipeline.process` [µs/sample, CPU time]",
                f"{_num(st['us_per_sample'], '.1f')} "
                f"(wall {_num(st.get('us_per_sample_wall'), '.0f')})",
                f"per-sample NumPy baseline {_num(st['baseline_us_per_sample'], '.0f')}",
                f"{_num(st['speedup_vs_baseline'], '.1f')}× faster",
                _goal_cell(g.get("stream")),
            ]
        )
    la = doc.get("sections", {}).get("latency")
    if la:
        b = la["baseline_stats"]
        rows.append(
            [
                "service latency at 1 kHz, send → published result, p50 / p99 [ms]",
                f"{_num(la['p50_ms'], '.2f')} / {_num(la['p99_ms'], '.2f')}",
                f"transport only (dummy pipeline) {_num(b['p50_ms'], '.2f')} / "
                f"{_num(b['p99_ms'], '.2f')}",
                f"{_num(la['p99_ratio'], '.1f')}× (p99)",
                _goal_cell(g.get("latency_p99")),
            ]
        )
        rows.append(
            [
                "CPU share at 1 kHz (whole process, 1.0 = one core)",
                _num(la["cpu_share"], ".2f"),
                f"transport only {_num(b['cpu_share'], '.2f')}",
                f"{_num(la['cpu_share_ratio'], '.1f')}×",
                "",
            ]
        )
    ca = doc.get("sections", {}).get("capacity")
    if ca:
        top = ca["steps"][-1] if ca.get("steps") else {}
        rows.append(
            [
                "capacity of `loadtwin serve` (display, recorder) fed by `loadtwin replay`: "
                "highest rate of the ladder with no shed/drop/loss and result age p99 ≤ "
                f"50 ms [Hz] (last step tried: {_num(top.get('rate_hz'), '.0f')} Hz, age p99 "
                f"{_num(top.get('age_p99_ms'), '.1f')} ms, shed {top.get('shed', '-')})",
                _num(ca.get("capacity_hz"), ".0f"),
                f"transport only {_num(ca.get('baseline_capacity_hz'), '.0f')}",
                f"{_num(ca.get('capacity_vs_transport'), '.2f')}×",
                _goal_cell(g.get("capacity")),
            ]
        )
    su = doc.get("sections", {}).get("startup")
    if su:
        for k, c in su["commands"].items():
            rows.append(
                [
                    f"start-up `{' '.join(c['argv'])}`, fresh process [s, wall, median of "
                    f"{su['runs']}]",
                    _num(c["median_s"], ".2f"),
                    f"`python -c pass` {_num(su['baseline_s'], '.2f')}",
                    f"{_num(c['ratio_vs_baseline'], '.1f')}×",
                    _goal_cell(g.get(f"startup_{k}")),
                ]
            )
    return rows


def accuracy_rows(doc: dict[str, Any]) -> list[list[str]]:
    rows = []
    for name, a in (doc.get("sections", {}).get("accuracy") or {}).items():
        ref = a.get("reference")
        refs = (
            f"{ref['E_percent']:.2f} / {ref['E_mvrms_percent']:.2f} ({ref['source']})"
            if ref
            else "—"
        )
        fs = a.get("full_scale_error_percent")
        rows.append(
            [
                f"`{name}`",
                a["test"],
                _num(a["E_percent"], ".2f"),
                _num(a["E_mvrms_percent"], ".2f"),
                "—" if fs is None else _num(fs, ".2f"),
                refs,
            ]
        )
    return rows


HEADLINE = (
    ("twin_rtf", "twin real-time factor [×]", True),
    ("stream_us_per_sample", "streaming pipeline [µs/sample]", False),
    ("latency_p99_ms", "latency p99 [ms]", False),
    ("capacity_hz", "serve capacity [Hz]", True),
    ("cpu_share", "CPU share at 1 kHz", False),
    ("peak_rss_mb_max", "peak memory, batch [MB]", False),
)
"""Figures compared with an earlier run: key, label, higher is better."""

ACCURACY_TOLERANCE = 0.05
"""Accuracy changes above this [percentage points] are flagged in the comparison."""


def compare_docs(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """Headline figures and accuracy of ``new`` against an earlier run ``old``.

    Returns ``{"against": old's created, "size", "figures": {key: {old, new, ratio}},
    "batch": {name: {...}}, "accuracy": {name: {metric: {old, new, change}}},
    "accuracy_worse": [names whose Ē or Ē_MvRMS rose by more than the tolerance]}``.
    """
    figs: dict[str, Any] = {}
    for key, _, _ in HEADLINE:
        a, b = old.get(key), new.get(key)
        figs[key] = {"old": a, "new": b, "ratio": (b / a) if a and b is not None else None}
    batch = {}
    for name, b in (new.get("batch_samples_per_s") or {}).items():
        a = (old.get("batch_samples_per_s") or {}).get(name)
        batch[name] = {"old": a, "new": b, "ratio": (b / a) if a and b is not None else None}
    acc: dict[str, Any] = {}
    worse = []
    for name, m in (new.get("accuracy") or {}).items():
        o = (old.get("accuracy") or {}).get(name) or {}
        acc[name] = {}
        for k in ("E_percent", "E_mvrms_percent"):
            a, b = o.get(k), m.get(k)
            ch = (b - a) if a is not None and b is not None else None
            acc[name][k] = {"old": a, "new": b, "change": ch}
            if ch is not None and ch > ACCURACY_TOLERANCE and name not in worse:
                worse.append(name)
    return {
        "against": old.get("created"),
        "size": old.get("size"),
        "size_now": new.get("size"),
        "figures": figs,
        "batch": batch,
        "accuracy": acc,
        "accuracy_worse": worse,
    }


def comparison_markdown(c: dict[str, Any]) -> str:
    """The comparison of :func:`compare_docs` as Markdown."""
    lines = [f"Against the run of {c.get('against')} ({c.get('size')}):", ""]
    if c.get("size") != c.get("size_now"):
        lines[0] += f" **another size than this run ({c.get('size_now')}): not comparable.**"
    rows = []
    labels = {k: lab for k, lab, _ in HEADLINE}
    for k, v in c["figures"].items():
        rows.append(
            [labels[k], _num(v["old"], ".4g"), _num(v["new"], ".4g"), _num(v["ratio"], ".2f")]
        )
    for name, v in c["batch"].items():
        rows.append(
            [
                f"batch `{name}` [samples/s]",
                _rate(v["old"]),
                _rate(v["new"]),
                _num(v["ratio"], ".2f"),
            ]
        )
    for name, m in c["accuracy"].items():
        for k, lab in (("E_percent", "Ē"), ("E_mvrms_percent", "Ē_MvRMS")):
            v = m[k]
            ch = v["change"]
            flag = " **worse**" if ch is not None and ch > ACCURACY_TOLERANCE else ""
            rows.append(
                [
                    f"`{name}` {lab} [%]",
                    _num(v["old"], ".2f"),
                    _num(v["new"], ".2f"),
                    ("—" if ch is None else f"{ch:+.2f} points") + flag,
                ]
            )
    lines += _table(["figure", "before", "now", "now / before"], rows)
    if c["accuracy_worse"]:
        lines += [
            "",
            "**Accuracy got worse** (by more than "
            f"{ACCURACY_TOLERANCE} points): {', '.join(c['accuracy_worse'])}.",
        ]
    return "\n".join(lines) + "\n"


def limit_lines(doc: dict[str, Any]) -> list[str]:
    """One line per missed goal: by how much, and what limits it, from this run's own
    breakdown (the profiles behind them: ``docs/performance.md``)."""
    g = doc.get("goals") or {}
    sec = doc.get("sections") or {}
    out = []
    tw = sec.get("twin") or {}
    if (g.get("twin_rtf") or {}).get("met") is False and tw:
        out.append(
            f"- **Twin {tw['rtf_cpu']:.0f}× < 50×** ({g['twin_rtf']['miss']}): a 1 ms step costs "
            f"{tw['step_us']:.0f} µs, of which MuJoCo's `mj_step1`+`mj_step2` "
            f"{tw['mujoco_step_us']:.0f} µs (alone it would run at "
            f"{1e3 / tw['mujoco_step_us']:.0f}×) and the twin's Python per-step work "
            f"(hydraulics, sensors, ground truth, log row) {tw['python_step_us']:.0f} µs; 50× "
            f"needs ≤ 20 µs per step."
        )
    ba = (sec.get("batch") or {}).get("per_method") or {}
    d = ba.get("dynamic")
    if (g.get("batch_dynamic") or {}).get("met") is False and d:
        out.append(
            f"- **Batch `dynamic` {_rate(d['samples_per_s'])} < 2 M samples/s** "
            f"({g['batch_dynamic']['miss']}): whole-log NumPy passes over {d['samples']:,} "
            f"samples; first run {_rate(d['first_run_samples_per_s'])}/s with "
            f"{d['sys_s'][0]:.1f} s in the kernel (first touch of fresh pages), wall-clock rate "
            f"{_rate(d['samples_per_s_wall'])}/s."
        )
    if (g.get("peak_rss") or {}).get("met") is False and ba:
        name, r = max(ba.items(), key=lambda kv: kv[1]["peak_rss_mb"])
        out.append(
            f"- **Peak memory {r['peak_rss_mb']:.0f} MB ≥ 2 GB** (`{name}`, "
            f"{g['peak_rss']['miss']}): {r['rss_before_estimate_mb']:.0f} MB before the "
            f"estimate (interpreter and imports {r['rss_after_imports_mb']:.0f} MB, the "
            f"{r['log_mb']:.0f} MB log), the rest is the estimate's whole-log temporaries "
            f"(≈ {r['peak_rss_mb'] - r['rss_before_estimate_mb']:.0f} MB: front-end states, "
            "kernel intermediates, the output frame)."
        )
    st = sec.get("stream") or {}
    if (g.get("stream") or {}).get("met") is False and st:
        b = st["breakdown_us"]
        alone_e = b.get("estimator_update_alone")
        alone_s = b.get("stability_evaluate_one_alone")
        out.append(
            f"- **Streaming {st['us_per_sample']:.0f} µs > 20 µs per sample** "
            f"({g['stream']['miss']}), inside the pipeline: the estimator's `update` "
            f"{b['estimator_update']:.0f} µs (alone, cache-warm: {_num(alone_e, '.0f')} µs), "
            f"the stability helper {b['stability_evaluate_one']:.0f} µs (alone: "
            f"{_num(alone_s, '.0f')} µs; plain floats, its support polygon rebuilt at every "
            "attitude change, 100 Hz on twin data), "
            + (
                f"the dynamic stability measure (`DynamicStream`: filters, Force-Angle, "
                f"time to tip) {b['dynamic_stability']:.0f} µs, "
                if "dynamic_stability" in b
                else ""
            )
            + "the pipeline's own work (result object, dicts, bucket weighing, status) "
            f"{b['pipeline_rest']:.0f} µs; CPython without a compiled kernel does not reach "
            "20 µs."
        )
    la = sec.get("latency") or {}
    if (g.get("latency_p99") or {}).get("met") is False and la:
        bs = la["baseline_stats"]
        out.append(
            f"- **Latency p99 {la['p99_ms']:.1f} ms > 5 ms** ({g['latency_p99']['miss']}): "
            f"p50 {la['p50_ms']:.2f} ms, the transport alone p99 {bs['p99_ms']:.1f} ms; "
            + (
                f"GC pauses up to {la['gc_max_pause_ms']:.1f} ms; "
                if (la.get("gc_max_pause_ms") or 0.0) >= 0.5 * la["p99_ms"]
                else f"not the GC (longest pause {_num(la.get('gc_max_pause_ms'), '.1f')} ms): "
            )
            + f"the process was preempted {la.get('involuntary_context_switches')} times "
            f"in {la.get('duration_s')} s (load average "
            f"{_num(la.get('load_average_1min'), '.1f')} on "
            f"{(doc.get('machine') or {}).get('cores')} cores)."
        )
    return out


def markdown(
    doc: dict[str, Any], heading: str = "##", details: str | None = "docs/performance.md"
) -> str:
    """The benchmark as Markdown: headline table, accuracy table, machine, wall times."""
    size = doc.get("size", "full")
    lines = [f"{heading} Performance", ""]
    lines.append(
        f"`loadtwin bench{'' if size == 'full' else ' --' + size}` "
        f"({doc.get('created', '?')}, loadtwin {doc.get('loadtwin_version', '?')}), "
        f"on {machine_line(doc.get('machine', {}))}. Every figure is measured against "
        "its baseline in the same run; the ratio column compares them."
    )
    lines.append("")
    lines += _table(
        ["measure", "result", "baseline (same run)", "ratio", "goal"], summary_rows(doc)
    )
    acc = accuracy_rows(doc)
    if acc:
        lines += [
            "",
            "Accuracy of the same configurations on the twin's reproduction logs "
            "(Ē eq. 16, Ē_MvRMS eq. 18, from t = 2 s):",
            "",
        ]
        lines += _table(
            [
                "configuration",
                "test log",
                "Ē [%]",
                "Ē_MvRMS [%]",
                "full-scale error [%]",
                "paper Ē / Ē_MvRMS [%]",
            ],
            acc,
        )
    lim = limit_lines(doc)
    if lim:
        lines += ["", "Missed goals, what limits them (this run's breakdown):", "", *lim]
    wt = doc.get("wall_time_s") or {}
    if wt:
        parts = [f"{k} {v:.0f} s" for k, v in wt.items() if k != "total" and v is not None]
        lines += ["", f"Wall time {wt.get('total', 0):.0f} s ({', '.join(parts)})."]
    errs = doc.get("errors") or {}
    for sec, msg in errs.items():
        lines.append(f"\n**Section {sec} failed:** {msg}")
    if details:
        lines += ["", f"Details, profiles and what limits each figure: [{details}]({details})."]
    return "\n".join(lines) + "\n"


def update_section(path: str | Path, body: str, marker: str = "bench") -> Path:
    """Replace the text between ``<!-- {marker}:start -->`` and ``<!-- {marker}:end -->`` in
    ``path`` with ``body``; append the markers (and ``body``) at the end if absent. Nothing
    outside the markers changes."""
    p = Path(path)
    text = p.read_text(encoding="utf-8") if p.exists() else ""
    start, end = f"<!-- {marker}:start -->", f"<!-- {marker}:end -->"
    block = f"{start}\n{body.rstrip()}\n{end}"
    pat = re.compile(re.escape(start) + r".*?" + re.escape(end), re.DOTALL)
    if pat.search(text):
        new = pat.sub(lambda _m: block, text, count=1)
    else:
        new = text + ("" if text.endswith("\n") or not text else "\n") + "\n" + block + "\n"
    write_text_atomic(p, new)
    return p

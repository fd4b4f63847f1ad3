"""Operator weighing: buckets from fill/dump events, loads with a target, tickets.

On the twin: the ``truck-loading`` scenario (five buckets of 450-780 kg) through the default
dynamic estimator, calibrated on a 30 s empty calibration run of the same machine as built
(seed 0); the buckets are weighed from the sensor channels only (``true_*`` is read only to
score). Synthetic streams inject the faults: a jerk mid-lift, a bucket that never settles, a
zero while loaded.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loadtwin.estimation.weighing import (
    BucketTracker,
    LoadBook,
    WeighingConfig,
    ZeroRefusedError,
    day_summary,
    weigh_estimate,
    weigh_log,
    write_ticket,
)
from loadtwin.estimation.weighing.events import BucketRecord
from loadtwin.estimation.weighing.loads import read_tickets_csv
from loadtwin.machine import load_machine

MACHINE = load_machine()
FS = MACHINE.spec.loader.rated_payload  # [kg] full scale
TRUE_BUCKETS = (620.0, 780.0, 540.0, 700.0, 450.0)  # the truck-loading scenario's buckets


def truth_of(df: Any) -> tuple[list[tuple[float, float, float]], np.ndarray]:
    """Per true bucket (t_full, t_dump, mass) from ``true_payload_mass``, and the dump times."""
    t = df["t"].to_numpy()
    m = df["true_payload_mass"].to_numpy()
    dumps = t[1:][(m[:-1] > 0) & (m[1:] == 0)]
    out = []
    for td in dumps:
        before = (t < td) & (m > 0)
        mass = float(m[before][-1])
        t_full = float(t[before & (m == mass)][0])
        out.append((t_full, float(td), mass))
    return out, dumps


@pytest.fixture(scope="module")
def truck() -> dict[str, Any]:
    pytest.importorskip("mujoco")
    from loadtwin.estimation import make_estimator
    from loadtwin.twin import simulate

    cal = simulate("calibration", MACHINE, seed=0, duration=30.0)
    est = make_estimator("dynamic", MACHINE).calibrate(cal.df, 0.0)
    run = simulate("truck-loading", MACHINE, seed=0)
    out = est.estimate(run.df)
    return {"df": run.df, "est": est, "out": out, "run": run}


def weigh(truck: dict[str, Any], target: float | None = None) -> Any:
    cfg = WeighingConfig(full_scale=FS)
    return weigh_estimate(truck["df"], truck["out"], cfg, target_kg=target)


def test_truck_buckets_within_one_percent_of_full_scale(truck: dict[str, Any]) -> None:
    """Each bucket within 1 % FS of its truth, the total within 1 % of the true total, and
    after every dump the payload shown under 2 % FS from 1 s on until the next fill."""
    df = truck["df"]
    res = weigh(truck)
    true, dumps = truth_of(df)
    assert [m for _, _, m in true] == list(TRUE_BUCKETS)
    assert len(res.buckets) == len(TRUE_BUCKETS)
    t = df["t"].to_numpy()
    errs = []
    for b, (t_full, t_dump, mass) in zip(res.buckets, true, strict=True):
        assert b.ok, b
        assert b.method == "hold"
        assert t_full - 3.0 < b.t_start < t_full and t_dump < b.t_end < t_dump + 1.0
        errs.append(b.weight_kg - mass)
        assert abs(b.weight_kg - mass) <= 0.01 * FS, (b.index, b.weight_kg, mass)
        # the sigma is not a decoration: the error within 3 sigma
        assert abs(b.weight_kg - mass) <= 3.0 * b.sigma_kg, (b.index, b.weight_kg, b.sigma_kg)
    total = sum(b.weight_kg for b in res.buckets)
    true_total = sum(TRUE_BUCKETS)
    shown_after = []
    for k, td in enumerate(dumps):
        t_next = true[k + 1][0] - 3.0 if k + 1 < len(true) else t[-1]  # next fill starts
        sel = (t >= td + 1.0) & (t < t_next)
        shown_after.append(float(np.abs(res.shown[sel]).max()))
    print(
        f"\nbucket errors {np.round(errs, 1).tolist()} kg (1 % FS = {0.01 * FS:.0f} kg); "
        f"total {total:.0f} kg vs {true_total:.0f} kg ({(total / true_total - 1) * 100:+.2f} %); "
        f"max |shown| from 1 s after each dump {np.round(shown_after, 1).tolist()} kg"
    )
    assert abs(total - true_total) <= 0.01 * true_total
    assert max(shown_after) < 0.02 * FS


def test_stream_pipeline_gives_the_same_buckets_as_the_batch(
    truck: dict[str, Any], tmp_path: Path
) -> None:
    """``serve``'s pipeline (the streaming estimator, per sample) and ``loadtwin buckets``
    (the batch estimate through the same detector) find the same buckets."""
    from loadtwin.estimation import load_calibration
    from loadtwin.io.schema import SENSOR_CHANNELS
    from loadtwin.realtime.pipeline import AssessmentPipeline

    df = truck["df"]
    # a fresh estimator from the file, as serve loads it
    est = load_calibration(truck["est"].save(tmp_path / "cal.json"), MACHINE)
    pipe = AssessmentPipeline(MACHINE, est, target_kg=2000.0)
    names = ["t", *(c.name for c in SENSOR_CHANNELS)]
    cols = [df[n].to_numpy(float).tolist() for n in names]
    for row in zip(*cols, strict=True):
        pipe.process(dict(zip(names, row, strict=True)))
    batch = weigh(truck, target=2000.0)
    s = [(b.index, b.method, b.flags) for b in pipe.buckets.buckets]
    assert s == [(b.index, b.method, b.flags) for b in batch.buckets]
    for a, b in zip(pipe.buckets.buckets, batch.buckets, strict=True):
        assert a.weight_kg == pytest.approx(b.weight_kg, abs=0.5)
        assert a.t_start == pytest.approx(b.t_start, abs=0.01)
        assert a.t_end == pytest.approx(b.t_end, abs=0.01)
    assert [t["buckets"] for t in pipe.loads.closed] == [t["buckets"] for t in batch.loads.closed]
    assert len(batch.loads.closed) == 1 and batch.loads.closed[0]["buckets"] == [1, 2, 3]


# ------------------------------------------------------------------ synthetic fault streams
RATE = 1000.0


def cycle(
    mass: float,
    *,
    jerk_at: float | None = None,
    jerk_s: float = 0.3,
    slosh: float = 0.0,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """One bucket: 3 s empty, 2 s fill (curl), 1 s settle, lift −0.6 → 0.2 rad at
    0.15 rad/s, 3 s hold, tip, empty, return. ``jerk_at``: the estimate drops to 10 % for
    ``jerk_s`` at this arm angle; ``slosh``: ±amplitude [kg] at 1.3 Hz all through the carry."""
    rng = np.random.default_rng(seed)
    segs: list[tuple[float, Any, Any, Any]] = []  # (duration, arm(t), imp(t), mass(t))
    segs.append((3.0, lambda u: -0.6, lambda u: 0.0, lambda u: 0.0))
    segs.append((2.0, lambda u: -0.6, lambda u: 0.5 * u / 2.0, lambda u: mass * u / 2.0))
    segs.append((1.0, lambda u: -0.6, lambda u: 0.5, lambda u: mass))
    segs.append((0.8 / 0.15, lambda u: -0.6 + 0.15 * u, lambda u: 0.5, lambda u: mass))
    segs.append((3.0, lambda u: 0.2, lambda u: 0.5, lambda u: mass))
    segs.append((1.4, lambda u: 0.2, lambda u: 0.5 - 0.9 * u, lambda u: mass))
    segs.append((3.0, lambda u: 0.2, lambda u: -0.76, lambda u: 0.0))
    segs.append((3.2, lambda u: 0.2 - 0.25 * u, lambda u: -0.76 + 0.24 * u, lambda u: 0.0))
    segs.append((2.0, lambda u: -0.6, lambda u: 0.0, lambda u: 0.0))
    ts, arm, imp, m = [], [], [], []
    t0 = 0.0
    for dur, fa, fi, fm in segs:
        u = np.arange(0.0, dur, 1.0 / RATE)
        ts.append(t0 + u)
        arm.append(np.vectorize(fa)(u) + 0.0)
        imp.append(np.vectorize(fi)(u) + 0.0)
        m.append(np.vectorize(fm)(u) + 0.0)
        t0 += dur
    t, a, i, mm = (np.concatenate(x) for x in (ts, arm, imp, m))
    truth = mm.copy()
    if jerk_at is not None:
        k = int(np.argmax((a >= jerk_at) & (t > 5.0)))
        mm[k : k + int(jerk_s * RATE)] *= 0.1
    carry = (truth > 0) & (t > 6.0)
    mm[carry] += slosh * np.sin(2 * np.pi * 1.3 * t[carry])
    noise = rng.normal(0.0, 20.0, t.size)
    return {
        "t": t,
        "mass": mm + noise,
        "sigma": np.full(t.size, 25.0),
        "valid": np.ones(t.size, bool),
        "arm": a + rng.normal(0.0, 5e-4, t.size),
        "imp": i + rng.normal(0.0, 5e-4, t.size),
        "truth": truth,
    }


def run_stream(d: dict[str, np.ndarray]) -> Any:
    return weigh_log(
        d["t"], d["mass"], d["sigma"], d["valid"], d["arm"], d["imp"], WeighingConfig(full_scale=FS)
    )


def test_clean_synthetic_cycle_is_one_clean_bucket() -> None:
    res = run_stream(cycle(600.0))
    (b,) = res.buckets
    assert b.ok and b.method == "hold" and abs(b.weight_kg - 600.0) < 10.0
    assert res.loads.load.total_kg == b.weight_kg


@pytest.mark.parametrize("jerk_s", [0.3, 0.08])
def test_a_jerk_mid_lift_is_flagged_never_a_silent_total(jerk_s: float) -> None:
    """The estimate drops for a moment mid-lift (no tipping): a long drop reads as a dump and
    the load coming back as a new fill, both flagged; a short one is a resumed bucket, flagged.
    Flagged buckets wait as pending: the total does not count them silently."""
    res = run_stream(cycle(600.0, jerk_at=-0.2, jerk_s=jerk_s))
    flags = [set(b.flags) for b in res.buckets]
    print(f"\njerk {jerk_s:.2f} s: {[(b.index, round(b.weight_kg), b.flags) for b in res.buckets]}")
    assert res.buckets and all(flags), flags
    if jerk_s > 0.15:  # longer than dump_dwell_s: read as a dump, then a refill
        assert len(res.buckets) == 2
        assert "dump_in_lift" in flags[0] and "fill_in_lift" in flags[1]
    else:
        assert len(res.buckets) == 1 and "interrupted" in flags[0]
    ld = res.loads.load
    assert ld.total_kg == 0.0 and len(ld.pending) == len(res.buckets)
    assert ld.pending_kg > 0.0


def test_a_gap_in_the_estimate_over_a_dump_shows_no_old_load() -> None:
    """The estimate is not valid from the end of the carry to after the dump (a stream cut,
    or an estimator settling after it): ``stale_s`` after its last valid sample the payload
    shown is unknown (NaN, ``n/a`` on the page), not the load before the dump; it comes back
    with the estimate, empty, and the bucket keeps its weight. A blip shorter than
    ``stale_s`` changes nothing."""
    cfg = WeighingConfig(full_scale=FS)
    d = cycle(600.0)
    t = d["t"]
    t_tip = 3.0 + 2.0 + 1.0 + 0.8 / 0.15 + 3.0  # the tip segment's start in ``cycle``
    gap = (t >= t_tip - 0.5) & (t < t_tip + 2.0)
    blip = (t >= 1.0) & (t < 1.0 + 0.5 * cfg.stale_s)
    valid = ~(gap | blip)
    res = weigh_log(t, d["mass"], d["sigma"], valid, d["arm"], d["imp"], cfg)
    held = (t > t_tip - 1.0) & (t < t_tip - 0.5 + cfg.stale_s)
    assert np.all(np.abs(res.shown[held] - 600.0) < 15.0), res.shown[held]
    unknown = (t > t_tip - 0.5 + cfg.stale_s + 0.01) & (t < t_tip + 2.0)
    assert np.all(np.isnan(res.shown[unknown])), np.nanmax(res.shown[unknown])
    tipped = (t > t_tip + 0.5) & (t < t_tip + 2.0)  # dumping, then empty, without an estimate
    after = t > t_tip + 2.5
    assert np.all(np.abs(res.shown[after]) < 30.0)
    assert np.all(np.isfinite(res.shown[(t > 0.5) & (t < 5.0)]))  # the blip: still shown
    (b,) = res.buckets
    assert abs(b.weight_kg - 600.0) < 10.0
    # the same stream with the old rule (never stale) showed the load after the dump
    old = weigh_log(
        t, d["mass"], d["sigma"], valid, d["arm"], d["imp"], WeighingConfig(FS, stale_s=1e9)
    )
    assert np.nanmin(old.shown[tipped]) > 500.0


def test_a_bucket_that_never_settles_is_flagged() -> None:
    res = run_stream(cycle(600.0, slosh=200.0))
    (b,) = res.buckets
    assert "unsettled" in b.flags, b
    assert res.loads.load.total_kg == 0.0 and res.loads.load.pending == [b]


def test_zero_while_loaded_is_refused_and_zero_when_empty_tares() -> None:
    d = cycle(600.0)
    tr = BucketTracker(WeighingConfig(full_scale=FS))
    offset = 40.0  # the empty bucket reads 40 kg (drift)
    refused = zeroed = 0
    for k in range(d["t"].size):
        t = float(d["t"][k])
        ws = tr.update(
            t, float(d["mass"][k]) + offset, 25.0, True, float(d["arm"][k]), float(d["imp"][k])
        )
        if ws.state != "empty" and refused == 0:
            with pytest.raises(ZeroRefusedError, match="bucket is"):
                tr.zero()
            refused += 1
        if t > 2.5 and zeroed == 0:
            tr.zero()
            zeroed += 1
    assert refused == 1 and zeroed == 1
    assert tr.tare_kg == pytest.approx(offset, abs=5.0)
    (b,) = tr.buckets
    assert abs(b.weight_kg - 600.0) < 10.0  # weighed after the tare
    with pytest.raises(ZeroRefusedError, match="standing still"):
        BucketTracker(WeighingConfig(full_scale=FS)).zero()


# ------------------------------------------------------------------------- loads, tickets
def rec(i: int, kg: float, flags: list[str] | None = None) -> BucketRecord:
    return BucketRecord(
        index=i, t_start=i, t_end=i + 1, weight_kg=kg, sigma_kg=5.0, flags=flags or []
    )


def test_load_target_remaining_undo_accept_close() -> None:
    book = LoadBook(target_kg=2000.0, close_within_kg=50.0)
    assert book.add(rec(1, 700.0)) and book.add(rec(2, 650.0))
    assert not book.add(rec(3, 600.0, ["unsettled"]))
    ld = book.load
    assert ld.total_kg == 1350.0 and ld.remaining_kg == 650.0 and ld.pending_kg == 600.0
    assert book.undo_last() is not None and ld.total_kg == 700.0
    book.accept(3)
    assert ld.total_kg == 1300.0 and [b.index for b in ld.buckets] == [1, 3]
    with pytest.raises(ValueError, match="not pending"):
        book.accept(3)
    book.set_job(material="gravel", vehicle="TRK-12")
    with pytest.raises(ValueError, match="unknown job field"):
        book.set_job(colour="red")
    with pytest.raises(ValueError, match="positive"):
        book.set_target(-5.0)
    book.add(rec(4, 690.0))  # 1990 kg: within 50 kg of the target, the load closes
    assert len(book.closed) == 1 and book.load.number == 2 and book.load.target_kg == 2000.0
    t = book.closed[0]
    assert t["total_kg"] == 1990.0 and t["buckets"] == [1, 3, 4] and t["discarded"] == [2]
    assert t["job"] == {"material": "gravel", "vehicle": "TRK-12"}
    assert math.isclose(t["sigma_kg"], math.sqrt(3) * 5.0)


def test_tickets_are_written_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    book = LoadBook(target_kg=1000.0)
    book.add(rec(1, 500.0))
    t1 = book.close()
    j1, c = write_ticket(t1, tmp_path)
    assert json.loads(j1.read_text())["total_kg"] == 500.0
    book.add(rec(2, 800.0))
    t2 = book.close()
    good = c.read_bytes()

    def boom(*a: object, **k: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="No space"):
        write_ticket(t2, tmp_path)
    monkeypatch.undo()
    assert c.read_bytes() == good  # the old file, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ticket-0001.json", "tickets.csv"]
    write_ticket(t2, tmp_path)
    rows = read_tickets_csv(c)
    assert [r["ticket"] for r in rows] == ["1", "2"]
    days = day_summary(rows)
    assert len(days) == 1 and days[0]["loads"] == 2 and days[0]["total_kg"] == 1300.0


def test_buckets_cli_json_matches_the_library(truck: dict[str, Any], tmp_path: Path) -> None:
    import subprocess
    import sys

    log = truck["run"].write(tmp_path / "truck.parquet")
    cal = truck["est"].save(tmp_path / "cal.json")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "loadtwin.cli",
            "buckets",
            str(log),
            "--calibration",
            str(cal),
            "--target",
            "2000",
            "--json",
            "--tickets",
            str(tmp_path / "tickets"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    lib = weigh(truck, target=2000.0)
    assert [b["weight_kg"] for b in doc["buckets"]] == pytest.approx(
        [b.weight_kg for b in lib.buckets], abs=1e-6
    )
    assert set(doc["buckets"][0]) >= {
        "t_start",
        "t_end",
        "weight_kg",
        "sigma_kg",
        "method",
        "flags",
    }
    assert doc["loads"][0]["buckets"] == [1, 2, 3] and doc["loads"][0]["target_kg"] == 2000.0
    assert (tmp_path / "tickets" / "ticket-0001.json").exists()
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "loadtwin.cli",
            "buckets",
            str(log),
            "--calibration",
            str(cal),
            "--target",
            "-1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode != 0 and "--target" in bad.stderr


def test_serve_records_buckets_and_tickets_read_back_by_the_cli(
    truck: dict[str, Any], tmp_path: Path
) -> None:
    """The service with its recorder (as ``loadtwin serve --target 1300 --record``), fed the
    first two buckets of the truck log: the load closes at its target, the bucket and the
    ticket are in the recording, and ``loadtwin tickets`` gives them back (and writes them)."""
    import subprocess
    import sys

    from loadtwin.estimation import load_calibration
    from loadtwin.io.schema import SENSOR_CHANNELS
    from loadtwin.realtime.packets import encode_sensor
    from loadtwin.realtime.pipeline import AssessmentPipeline
    from loadtwin.realtime.recorder import McapRecorder
    from loadtwin.realtime.service import Service

    df = truck["df"]
    df = df[df["t"] < 42.0]  # two buckets: 620 + 780 kg
    est = load_calibration(truck["est"].save(tmp_path / "cal.json"), MACHINE)
    pipe = AssessmentPipeline(MACHINE, est, target_kg=1300.0)
    svc = Service(pipe)
    rec_path = tmp_path / "run.mcap"
    names = [c.name for c in SENSOR_CHANNELS]
    vals = df[names].to_numpy(float)
    ts = df["t"].to_numpy(float)
    with McapRecorder(rec_path) as rec:
        for i in range(ts.size):
            svc.handle(encode_sensor(i, float(ts[i]), vals[i]), float(ts[i]), now=float(ts[i]))
            for up in svc.drain():
                rec.record(up)
        assert rec.counts["/loadtwin/buckets"] == 2 and rec.counts["/loadtwin/tickets"] == 1
    (ticket,) = pipe.loads.closed
    assert ticket["buckets"] == [1, 2] and ticket["target_kg"] == 1300.0
    out = tmp_path / "out"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "loadtwin.cli",
            "tickets",
            str(rec_path),
            "--json",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    (back,) = doc["tickets"]
    assert back["buckets"] == [1, 2] and back["total_kg"] == pytest.approx(ticket["total_kg"])
    assert doc["days"][0]["loads"] == 1
    assert json.loads((out / "ticket-0001.json").read_text())["total_kg"] == back["total_kg"]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    p = subprocess.run(
        [sys.executable, "-m", "loadtwin.cli", "tickets", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.returncode == 1 and str(bad) in p.stderr

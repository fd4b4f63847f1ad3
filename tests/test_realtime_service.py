"""Service core (no sockets) and the MCAP recorder."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.realtime.packets import Fault, Status, encode_sensor
from loadtwin.realtime.recorder import (
    BUCKETS_TOPIC,
    RESULTS_TOPIC,
    SENSORS_TOPIC,
    TICKETS_TOPIC,
    McapRecorder,
)
from loadtwin.realtime.service import Pipeline, PipelineResult, Service
from loadtwin.realtime.stream import SensorWatchdog, SequenceTracker
from realtime_helpers import DummyPipeline, plausible_samples

VALS = plausible_samples(2000, seed=7)
K_CAP = SENSOR_NAMES.index("p_arm_cap")


def pkt(i: int, vals: np.ndarray | None = None) -> bytes:
    return encode_sensor(i, 0.001 * i, VALS[i] if vals is None else vals)


def make(pipeline: Pipeline | None = None, **kw: object) -> Service:
    return Service(pipeline or DummyPipeline(), SensorWatchdog(), SequenceTracker(), **kw)  # type: ignore[arg-type]


def test_dummy_pipeline_is_a_pipeline() -> None:
    assert isinstance(DummyPipeline(), Pipeline)


def test_pipeline_result_normalises_arrays() -> None:
    r = PipelineResult(
        1.0,
        1.0,
        0.1,
        True,
        0.3,
        5.0,
        [1, 2, 3],
        "ok",  # type: ignore[arg-type]
        support_polygon=[[0, 0], [1, 0], [1, 1]],
    )  # type: ignore[arg-type]
    assert r.cog.dtype == np.float64 and r.cog.shape == (3,)
    assert r.support_polygon is not None and r.support_polygon.shape == (3, 2)
    with pytest.raises(ValueError):
        r.cog[0] = 5.0


def test_handle_valid_packet() -> None:
    pipe = DummyPipeline()
    svc = make(pipe)
    res = svc.handle(pkt(0), recv_time=1.0)
    assert res is not None
    assert (res.seq, res.t) == (0, 0.0)
    assert res.payload_mass == pytest.approx(VALS[0, K_CAP] / 1e4)
    assert res.status is Status.OK and res.faults == Fault.NONE and not res.is_tick
    assert res.cog == (1.0, 0.0, 1.2)
    assert pipe.last_sample["t"] == 0.0 and pipe.last_sample["p_arm_cap"] == VALS[0, K_CAP]
    up = svc.last_update
    assert up is not None and up.result is res and up.sensor is not None
    assert up.pipeline is not None and up.pipeline.support_polygon is not None
    c = svc.counters()
    assert (c.received, c.accepted, c.published, c.malformed_total) == (1, 1, 1, 0)


def test_malformed_late_duplicate_dropped_and_counted() -> None:
    svc = make()
    assert svc.handle(pkt(5), 0.0) is not None
    assert svc.handle(b"garbage", 0.0) is None
    assert svc.handle(pkt(5)[:-3], 0.0) is None
    assert svc.handle(pkt(3), 0.0) is None  # late
    assert svc.handle(pkt(5), 0.0) is None  # duplicate
    # 6..8 missing: 9 is held in the reordering window until its timeout, then released
    # with the three missing samples bridged
    assert svc.handle(pkt(9), 0.0) is None
    assert svc.tick(0.001) is None
    res = svc.tick(0.006)
    assert res is not None and res.seq == 9 and not res.bridged
    c = svc.counters()
    assert c.received == 6 and c.accepted == 2 and c.late == 1 and c.duplicate == 1
    assert c.lost == 3 and c.malformed["magic"] == 1 and c.malformed["size"] == 1
    assert c.published == 5 and c.bridged == 3
    assert [u.result.seq for u in svc.drain()] == [5, 6, 7, 8, 9]


@pytest.mark.parametrize("status", ["warning", "danger", "unknown", "weird"])
def test_status_from_pipeline(status: str) -> None:
    res = make(DummyPipeline(status=status)).handle(pkt(0), 0.0)
    assert res is not None and res.status is Status.from_name(status)


def test_invalid_estimate_flag_keeps_status() -> None:
    res = make(DummyPipeline(status="warning", valid=False)).handle(pkt(0), 0.0)
    assert res is not None
    assert res.faults == Fault.INVALID_ESTIMATE and res.status is Status.WARNING


class Exploding:
    def __init__(self) -> None:
        self.n = 0

    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        self.n += 1
        if self.n % 2:
            raise RuntimeError("boom")
        return DummyPipeline().process(sample)


def test_pipeline_error_is_contained(caplog: pytest.LogCaptureFixture) -> None:
    svc = make(Exploding())
    r1 = svc.handle(pkt(0), 0.0)
    r2 = svc.handle(pkt(1), 0.001)
    assert r1 is not None and r1.status is Status.UNKNOWN and r1.faults == Fault.PIPELINE_ERROR
    assert math.isnan(r1.payload_mass)
    assert r2 is not None and r2.status is Status.OK
    assert svc.counters().pipeline_errors == 1
    assert "pipeline failed" in caplog.text


def test_frozen_sensor_makes_status_unknown() -> None:
    svc = make()
    out = []
    for i in range(600):
        v = VALS[i].copy()
        if i >= 100:
            v[K_CAP] = 5e6  # stuck from t = 0.1 s
        out.append(svc.handle(pkt(i, v), recv_time=0.001 * i))
    # flagged once the value has been identical for more than 0.2 s of packet time
    first = next(i for i, r in enumerate(out) if r is not None and r.faults & Fault.FROZEN)
    assert 0.001 * first - 0.1 == pytest.approx(0.2, abs=0.0015)
    r = out[-1]
    assert r is not None and r.status is Status.UNKNOWN
    assert r.faulted_channels() == ("p_arm_cap",)
    assert svc.counters().frozen_events == 1


def test_tick_flags_silent_stream_and_repeats() -> None:
    svc = make(stale_repeat=0.5)
    assert svc.tick(100.0) is None  # nothing received yet: not armed
    for i in range(50):
        svc.handle(pkt(i), recv_time=10.0 + 0.001 * i)
    last_rx = 10.049
    assert svc.next_deadline() == pytest.approx(last_rx + 0.2)
    assert svc.tick(last_rx + 0.1) is None
    r = svc.tick(last_rx + 0.2)
    assert r is not None and r.is_tick and r.status is Status.UNKNOWN
    assert r.faults & Fault.STALE and r.seq == 49
    assert r.payload_mass == pytest.approx(VALS[49, K_CAP] / 1e4)  # last known numbers
    assert len(r.faulted_channels()) == len(SENSOR_NAMES)
    assert svc.tick(last_rx + 0.3) is None
    assert svc.tick(last_rx + 0.71) is not None  # repeated every stale_repeat
    back = svc.handle(pkt(50), recv_time=11.0)
    assert back is not None and back.status is Status.OK and back.faults == Fault.NONE
    c = svc.counters()
    assert c.stale_events == 1 and c.published == 53


def test_mcap_recorder_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    svc = make(Exploding())
    with McapRecorder(path) as rec:
        for i in range(30):
            if svc.handle(pkt(i), 0.001 * i) is not None:
                assert svc.last_update is not None
                rec.record(svc.last_update)
        svc.handle(b"bad", 0.1)  # not recorded: nothing decoded
        tick = svc.tick(5.0)
        assert tick is not None and svc.last_update is not None
        rec.record(svc.last_update)  # a tick: result only
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {SENSORS_TOPIC, RESULTS_TOPIC, BUCKETS_TOPIC, TICKETS_TOPIC}
        assert all(c.message_encoding == "json" for c in topics.values())
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        for s in summary.schemas.values():
            assert json.loads(s.data)["type"] == "object"
        msgs: dict[str, list[dict[str, object]]] = {t: [] for t in topics}
        for _, channel, message in reader.iter_messages():
            msgs[channel.topic].append(json.loads(message.data))
    assert len(msgs[SENSORS_TOPIC]) == 30
    assert len(msgs[RESULTS_TOPIC]) == 31
    s0 = msgs[SENSORS_TOPIC][0]
    assert s0["seq"] == 0 and set(SENSOR_NAMES) <= set(s0)
    r0 = msgs[RESULTS_TOPIC][0]  # pipeline error: NaN written as null
    assert r0["payload_mass"] is None and r0["faults"] == ["pipeline_error"]
    assert r0["status"] == "unknown" and r0["status_code"] == 3
    assert msgs[RESULTS_TOPIC][1]["status"] == "ok"
    assert msgs[RESULTS_TOPIC][-1]["tick"] is True
    assert "stale" in msgs[RESULTS_TOPIC][-1]["faults"]  # type: ignore[operator]


def test_recorder_rejects_bad_compression(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="compression"):
        McapRecorder(tmp_path / "x.mcap", compression="gzip")

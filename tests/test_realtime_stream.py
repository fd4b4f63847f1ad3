"""SequenceTracker (with 32-bit wrap) and SensorWatchdog (stale and frozen, injected times)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.realtime.packets import Fault, SensorPacket
from loadtwin.realtime.stream import (
    DEFAULT_FREEZE_TIMES,
    Counters,
    SensorWatchdog,
    SequenceTracker,
    SeqVerdict,
)
from realtime_helpers import plausible_samples

A, L, D, J = SeqVerdict.ACCEPTED, SeqVerdict.LATE, SeqVerdict.DUPLICATE, SeqVerdict.JUMP
M32 = 2**32


def feed(tr: SequenceTracker, seqs: list[int]) -> list[SeqVerdict]:
    return [tr.accept(s) for s in seqs]


def test_in_order_gap_late_duplicate() -> None:
    tr = SequenceTracker()
    assert feed(tr, [10, 11, 12, 15, 13, 15, 16, 11, 16]) == [A, A, A, A, L, D, A, D, D]
    assert (tr.accepted, tr.lost, tr.late, tr.duplicate, tr.newest) == (5, 2, 1, 3, 16)


def test_wrap_around() -> None:
    tr = SequenceTracker()
    seqs = [M32 - 3, M32 - 2, M32 - 1, 0, 1, 3, M32 - 1, 2, 4]
    assert feed(tr, seqs) == [A, A, A, A, A, A, D, L, A]
    assert tr.lost == 1 and tr.late == 1 and tr.newest == 4
    # the encoder's modulo is applied here as well
    assert tr.accept(M32 + 5) is A and tr.newest == 5


def test_late_beyond_duplicate_window_is_late() -> None:
    tr = SequenceTracker(window=8)
    feed(tr, list(range(100)))
    assert tr.accept(95) is D
    assert tr.accept(50) is L


def test_forward_jump_beyond_dropout_is_a_resync_not_a_loss() -> None:
    tr = SequenceTracker(max_dropout=100)
    assert feed(tr, [0, 1, 2, 50, 10_000, 10_001, 10_002]) == [A, A, A, A, J, J, A]
    assert tr.lost == 47 and tr.resyncs == 1 and tr.accepted == 5 and tr.rejected_jumps == 2


def test_sender_restart_resyncs_after_three_packets() -> None:
    tr = SequenceTracker(max_misorder=100)
    feed(tr, list(range(5000, 5100)))
    # a replay restarted at 0: two packets are dropped, the third confirms the jump
    assert feed(tr, [0, 1, 2, 3]) == [J, J, A, A]
    assert tr.resyncs == 1 and tr.newest == 3 and tr.rejected_jumps == 2


def test_far_forward_jump_needs_confirmation() -> None:
    # one stray packet far ahead (a spoof) neither moves the reference nor drops the stream
    tr = SequenceTracker()
    feed(tr, list(range(100)))
    assert feed(tr, [100 + 900, 100, 101, 102]) == [J, A, A, A]
    assert (tr.newest, tr.late, tr.lost, tr.resyncs) == (102, 0, 0, 0)
    # a consistent run ahead without the old stream going on is followed after `confirm`
    assert feed(tr, [5000, 5001, 5002, 5003]) == [J, J, A, A]
    assert tr.resyncs == 1 and tr.lost == 5000 - 103  # 103..4999; 5000, 5001 rejected


def test_lone_stray_packet_does_not_resync() -> None:
    tr = SequenceTracker(max_misorder=100)
    feed(tr, list(range(5000, 5010)))
    assert feed(tr, [7, 5010, 8, 5011, 9, 5012]) == [J, A, J, A, J, A]
    assert tr.resyncs == 0


@settings(max_examples=200, deadline=None, database=None)
@given(
    start=st.integers(0, M32 - 1),
    steps=st.lists(st.integers(-5, 5), min_size=1, max_size=200),
)
def test_property_accepted_strictly_increase_mod_2_32(start: int, steps: list[int]) -> None:
    tr = SequenceTracker()
    seq, last = start, None
    for s in steps:
        seq = (seq + s) % M32
        if tr.accept(seq) is A:
            if last is not None:
                assert 0 < (seq - last) % M32 < M32 // 2
            last = seq
    assert tr.accepted + tr.late + tr.duplicate + tr.rejected_jumps == len(steps)


def test_accepted_plus_lost_is_the_span() -> None:
    rng = np.random.default_rng(1)
    seqs = [int(s) for s in np.sort(rng.choice(100_000, 5000, replace=False)) + (M32 - 50_000)]
    tr = SequenceTracker()
    feed(tr, [s % M32 for s in seqs])
    assert tr.accepted + tr.lost == seqs[-1] - seqs[0] + 1


# ---------------------------------------------------------------- watchdog

DT = 0.001  # 1 kHz packets


def stream(n: int, t0: float = 0.0, frozen: dict[str, float] | None = None) -> list[SensorPacket]:
    """n noisy packets at 1 kHz; channels in `frozen` stuck at the given value."""
    vals = plausible_samples(n, seed=3)
    idx = {name: k for k, name in enumerate(SENSOR_NAMES)}
    for name, v in (frozen or {}).items():
        vals[:, idx[name]] = v
    return [SensorPacket(i, t0 + i * DT, tuple(vals[i])) for i in range(n)]


def test_default_freeze_times() -> None:
    assert DEFAULT_FREEZE_TIMES["p_arm_cap"] == 0.2
    assert DEFAULT_FREEZE_TIMES["gyro_z"] == 0.2
    assert DEFAULT_FREEZE_TIMES["pitch"] == 0.2
    assert DEFAULT_FREEZE_TIMES["arm_angle"] == 0.5
    assert DEFAULT_FREEZE_TIMES["implement_angle"] == 0.5
    with pytest.raises(ValueError, match="unknown channel"):
        SensorWatchdog(freeze_times={"nope": 1.0})
    with pytest.raises(ValueError):
        SensorWatchdog(timeout=0.0)


def test_not_armed_before_first_packet() -> None:
    wd = SensorWatchdog()
    assert wd.check(1e6).ok and wd.deadline() is None


def test_silent_stream_flagged_within_200ms() -> None:
    wd = SensorWatchdog(timeout=0.2)
    pkts = stream(100)
    for p in pkts:
        st_ = wd.observe(p, recv_time=10.0 + p.t)
    assert st_.ok
    last = 10.0 + pkts[-1].t
    assert wd.deadline() == pytest.approx(last + 0.2)
    assert wd.check(last + 0.199).ok
    s = wd.check(last + 0.2)
    assert s.stale and s.faults == Fault.STALE
    assert s.fault_channels == (1 << len(SENSOR_NAMES)) - 1
    assert wd.deadline() is None
    assert wd.check(last + 5.0).stale and wd.stale_events == 1
    # the next packet clears it
    assert wd.observe(stream(1, t0=1.0)[0], last + 5.0).ok
    assert wd.stale_events == 1


@pytest.mark.parametrize("name", ["p_arm_cap", "p_imp_rod", "gyro_y", "acc_x", "roll"])
def test_frozen_pressure_or_imu_flagged_within_200ms(name: str) -> None:
    wd = SensorWatchdog()
    k = SENSOR_NAMES.index(name)
    good = stream(300)
    for p in good:
        assert wd.observe(p, p.t).ok
    stuck_at = good[-1].values[k]
    t_freeze = good[-1].t  # last change
    for p in stream(400, t0=good[-1].t + DT, frozen={name: stuck_at}):
        s = wd.observe(p, p.t)
        if p.t - t_freeze <= 0.2:
            assert s.ok, p.t - t_freeze
        else:
            assert s.frozen == (name,) and s.faults == Fault.FROZEN
            assert s.fault_channels == 1 << k
    assert wd.frozen_events == 1
    # recovers when the value moves again
    assert wd.observe(stream(2, t0=10.0)[1], 10.0).ok


def test_camera_angle_may_repeat_for_half_a_second() -> None:
    wd = SensorWatchdog()
    pkts = stream(1000)
    # a 30 Hz camera: the arm angle repeats for ~33 ms between frames: never frozen
    vals = [list(p.values) for p in pkts]
    for i, v in enumerate(vals):
        v[SENSOR_NAMES.index("arm_angle")] = vals[i - i % 33][SENSOR_NAMES.index("arm_angle")]
        assert wd.observe(SensorPacket(i, pkts[i].t, tuple(v)), pkts[i].t).ok
    # stuck for 0.4 s: still fine; beyond 0.5 s: frozen
    t0 = pkts[-1].t
    for p in stream(700, t0=t0 + DT, frozen={"arm_angle": 0.3}):
        s = wd.observe(p, p.t)
        assert s.ok == (p.t - (t0 + DT) <= 0.5)


def test_freeze_check_can_be_disabled_per_channel() -> None:
    wd = SensorWatchdog(freeze_times={"p_arm_cap": None, "p_arm_rod": math.inf})
    for p in stream(1000, frozen={"p_arm_cap": 1e6, "p_arm_rod": 2e6}):
        assert wd.observe(p, p.t).ok


def test_whole_packet_repeated_is_not_a_freeze() -> None:
    wd = SensorWatchdog()
    p0 = stream(1)[0]
    for i in range(1000):
        assert wd.observe(SensorPacket(i, i * DT, p0.values), i * DT).ok


def test_time_going_back_resets_freeze_state() -> None:
    wd = SensorWatchdog()
    for p in stream(400, frozen={"p_arm_cap": 1e6}):
        s = wd.observe(p, p.t)
    assert s.frozen == ("p_arm_cap",)
    assert wd.observe(stream(1, t0=0.0)[0], 1.0).ok


def test_counters_defaults() -> None:
    c = Counters()
    assert c.malformed_total == 0 and set(c.malformed) == {
        "size",
        "magic",
        "version",
        "nan",
        "range",
        "auth",
    }
    assert c.as_dict()["malformed"] == dict(c.malformed)


def test_counters_in_packet_order() -> None:
    from loadtwin.realtime.packets import RESULT_COUNTERS

    fields = {k: 0 for k in Counters.__dataclass_fields__ if k != "malformed"}
    vals = {k: i + 1 for i, k in enumerate(sorted(fields))}
    c = Counters(**vals, malformed={"size": 101, "auth": 106})  # type: ignore[arg-type]
    got = dict(zip(RESULT_COUNTERS, c.packet_counters(), strict=True))
    assert got["malformed_size"] == 101 and got["malformed_auth"] == 106
    assert got["malformed_nan"] == 0
    for k, v in vals.items():
        assert got.get(k, v) == v

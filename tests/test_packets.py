"""Packet formats: layout, round trips, every rejection reason."""

from __future__ import annotations

import math
import re
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import loadtwin.realtime.packets as pk
from loadtwin.errors import LoadtwinError, PacketError
from loadtwin.io.schema import SENSOR_CHANNELS, SENSOR_NAMES
from loadtwin.realtime.packets import (
    RESULT_COUNTERS,
    RESULT_FLAG_TICK,
    RESULT_SIZE,
    RESULT_V1_SIZE,
    SENSOR_SIZE,
    Fault,
    ResultFlag,
    ResultPacket,
    SensorPacket,
    Status,
    decode_result,
    decode_sensor,
    encode_result,
    encode_sensor,
)

MID = [0.5 * (c.lo + c.hi) for c in SENSOR_CHANNELS]


def _table(title: str) -> list[tuple[int, int, str, str]]:
    """(offset, size, type, field) rows of one layout table in the module docstring."""
    doc = pk.__doc__ or ""
    part = doc[doc.index(title) :]
    rows: list[tuple[int, int, str, str]] = []
    for line in part.splitlines()[4:]:
        if line.startswith("======") and rows:
            break
        m = re.match(r"(\d+)\s+(\d+)\s+(\S+)\s+(.+?)\s{2,}", line + "  ")
        if m:
            rows.append((int(m[1]), int(m[2]), m[3], m[4].split()[0]))
    return rows


def test_sizes() -> None:
    assert SENSOR_SIZE == 20 + 8 * len(SENSOR_NAMES) == 140
    assert RESULT_V1_SIZE == 92
    assert RESULT_SIZE == 100 + 4 * len(RESULT_COUNTERS) == 204


def test_sensor_docstring_table_matches_layout_and_schema() -> None:
    rows = _table("Sensor packet ``LTSP``")
    assert [r[3] for r in rows] == ["magic", "version", "flags", "seq", "t", *SENSOR_NAMES]
    offset = 0
    for off, size, _, _ in rows:
        assert off == offset
        offset += size
    assert offset == SENSOR_SIZE
    data = encode_sensor(7, 1.5, MID)
    for (off, _, typ, name), k in zip(rows[5:], range(len(SENSOR_NAMES)), strict=True):
        assert typ == "float64"
        assert struct.unpack_from("<d", data, off)[0] == MID[k], name


def test_result_docstring_table_matches_layout() -> None:
    rows = _table("Result packet ``LTRS``")
    offset = 0
    for off, size, _, _ in rows:
        assert off == offset
        offset += size
    assert offset == RESULT_SIZE
    assert [r[3] for r in rows][8:13] == ["min_margin", "allowable_kg", "cog_x", "cog_y", "cog_z"]


def test_sensor_round_trip() -> None:
    vals = np.array(MID) + 0.01
    pkt = decode_sensor(encode_sensor(42, 12.25, vals))
    assert pkt == SensorPacket(seq=42, t=12.25, values=tuple(vals), flags=0)
    d = pkt.as_dict()
    assert list(d) == ["t", *SENSOR_NAMES]
    assert d["p_arm_cap"] == vals[11]
    np.testing.assert_array_equal(pkt.array(), vals)
    assert decode_sensor(pkt.to_bytes()) == pkt
    assert decode_sensor(bytearray(pkt.to_bytes())) == pkt
    assert decode_sensor(memoryview(pkt.to_bytes())) == pkt


def test_sensor_seq_wraps_and_flags_kept() -> None:
    assert decode_sensor(encode_sensor(2**32 + 5, 0.0, MID)).seq == 5
    assert decode_sensor(encode_sensor(-1, 0.0, MID)).seq == 2**32 - 1
    assert decode_sensor(encode_sensor(1, 0.0, MID, flags=0xBEEF)).flags == 0xBEEF


def test_encoder_rejects_wrong_length() -> None:
    with pytest.raises(ValueError, match="15"):
        encode_sensor(0, 0.0, MID[:-1])


def _reason(data: bytes) -> str:
    with pytest.raises(PacketError) as ei:
        decode_sensor(data)
    assert isinstance(ei.value, LoadtwinError)
    return ei.value.reason


def test_sensor_rejection_reasons() -> None:
    good = encode_sensor(1, 0.5, MID)
    assert _reason(b"") == "size"
    assert _reason(b"LTS") == "size"
    assert _reason(b"LTSP\x01") == "size"
    assert _reason(good[:-1]) == "size"
    assert _reason(good + b"\0") == "size"
    assert _reason(b"XTSP" + good[4:]) == "magic"
    assert _reason(encode_result(_result())) == "magic"
    assert _reason(good[:4] + struct.pack("<H", 2) + good[6:]) == "version"
    # version is checked before size: a future version may have another size
    assert _reason(good[:4] + struct.pack("<H", 2) + good[6:40]) == "version"
    assert _reason(encode_sensor(1, math.nan, MID)) == "nan"
    assert _reason(encode_sensor(1, math.inf, MID)) == "nan"
    for k in range(len(MID)):
        for bad in (math.nan, math.inf, -math.inf):
            v = list(MID)
            v[k] = bad
            assert _reason(encode_sensor(1, 0.0, v)) == "nan"


@pytest.mark.parametrize("k", range(len(SENSOR_CHANNELS)))
def test_sensor_range_inclusive(k: int) -> None:
    c = SENSOR_CHANNELS[k]
    for ok in (c.lo, c.hi):
        v = list(MID)
        v[k] = ok
        decode_sensor(encode_sensor(1, 0.0, v))
    for bad in (np.nextafter(c.lo, -np.inf), np.nextafter(c.hi, np.inf), 1e300):
        v = list(MID)
        v[k] = float(bad)
        with pytest.raises(PacketError) as ei:
            decode_sensor(encode_sensor(1, 0.0, v))
        assert ei.value.reason == "range"
        assert c.name in str(ei.value)


def _result(**kw: object) -> ResultPacket:
    base: dict[str, object] = dict(
        seq=9,
        t=3.5,
        payload_mass=812.5,
        payload_mvrms=800.0,
        payload_sigma=12.0,
        min_margin=0.31,
        allowable_kg=410.0,
        cog=(1.1, -0.02, 1.3),
        status=Status.WARNING,
        faults=Fault.FROZEN | Fault.INVALID_ESTIMATE,
        fault_channels=0b101,
        flags=0,
        age=0.0125,
        counters=tuple(range(len(RESULT_COUNTERS))),
    )
    base.update(kw)
    return ResultPacket(**base)  # type: ignore[arg-type]


def test_result_round_trip() -> None:
    r = _result()
    data = encode_result(r)
    assert len(data) == RESULT_SIZE
    assert decode_result(data) == r
    assert r.faulted_channels() == (SENSOR_NAMES[0], SENSOR_NAMES[2])
    d = r.as_dict()
    assert d["status"] == "warning"
    assert d["faults"] == ["frozen", "invalid_estimate"]
    assert d["tick"] is False


def test_result_round_trip_nan_and_tick() -> None:
    r = _result(
        payload_mass=math.nan, min_margin=math.nan, cog=(math.nan,) * 3, flags=RESULT_FLAG_TICK
    )
    back = decode_result(encode_result(r))
    assert encode_result(back) == encode_result(r)
    assert math.isnan(back.payload_mass) and back.is_tick
    assert back.status is Status.WARNING and back.faults == r.faults


def test_result_rejections() -> None:
    good = encode_result(_result())
    for data, reason in [
        (good[:-1], "size"),
        (b"LTSP" + good[4:], "magic"),
        (good[:4] + b"\x09\x00" + good[6:], "version"),
        (encode_result(_result(t=math.nan)), "nan"),
        (good[:84] + b"\x04" + good[85:], "range"),
    ]:
        with pytest.raises(PacketError) as ei:
            decode_result(data)
        assert ei.value.reason == reason


def test_status_from_name() -> None:
    assert Status.from_name("ok") is Status.OK
    assert Status.from_name(" Danger ") is Status.DANGER
    assert Status.from_name("tipping!") is Status.UNKNOWN


_in_range = st.tuples(
    *(st.floats(c.lo, c.hi, allow_nan=False, allow_infinity=False) for c in SENSOR_CHANNELS)
)
_finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None, database=None)
@given(seq=st.integers(0, 2**32 - 1), t=_finite, vals=_in_range)
def test_sensor_round_trip_property(seq: int, t: float, vals: tuple[float, ...]) -> None:
    pkt = decode_sensor(encode_sensor(seq, t, vals))
    assert (pkt.seq, pkt.t, pkt.values) == (seq, t, vals)


@settings(max_examples=300, deadline=None, database=None)
@given(
    seq=st.integers(0, 2**32 - 1),
    t=_finite,
    nums=st.lists(st.floats(), min_size=8, max_size=8),
    status=st.sampled_from(list(Status)),
    faults=st.integers(0, 15),
    chans=st.integers(0, 2**15 - 1),
    flags=st.integers(0, 2**16 - 1),
)
def test_result_round_trip_property(
    seq: int, t: float, nums: list[float], status: Status, faults: int, chans: int, flags: int
) -> None:
    m, mv, sd, margin, allow, cx, cy, cz = nums
    r = ResultPacket(
        seq, t, m, mv, sd, margin, allow, (cx, cy, cz), status, Fault(faults), chans, flags
    )
    data = encode_result(r)
    assert encode_result(decode_result(data)) == data


def test_result_v2_carries_flags_age_event_counters() -> None:
    flags = int(ResultFlag.LAGGING | ResultFlag.BRIDGED | ResultFlag.STEADY | ResultFlag.EVENT)
    r = _result(flags=flags, event=3, counters=tuple(7 * k for k in range(len(RESULT_COUNTERS))))
    back = decode_result(encode_result(r))
    assert back == r and back.version == 2
    assert back.lagging and back.bridged and back.event == 3 and back.age == 0.0125
    assert back.counter("lost") == 7 * RESULT_COUNTERS.index("lost")
    assert back.as_dict()["flags"] == ["lagging", "bridged", "steady", "event"]
    # saturating, not wrapping
    big = decode_result(encode_result(_result(counters=(2**40,) * len(RESULT_COUNTERS))))
    assert set(big.counters) == {2**32 - 1}


def test_result_v1_still_decoded_and_encoded_on_request() -> None:
    r = _result()
    v1 = encode_result(r, version=1)
    assert len(v1) == RESULT_V1_SIZE
    back = decode_result(v1)
    assert back.version == 1 and math.isnan(back.age) and set(back.counters) == {0}
    assert (back.seq, back.t, back.payload_mass, back.status, back.faults) == (
        r.seq,
        r.t,
        r.payload_mass,
        r.status,
        r.faults,
    )
    # a v2-sized buffer labelled v1 (or the reverse) is a size error naming the version
    with pytest.raises(PacketError, match="for version 1") as ei:
        decode_result(v1[:4] + struct.pack("<H", 1) + encode_result(r)[6:])
    assert ei.value.reason == "size"


def test_result_unknown_version_names_the_known_ones() -> None:
    data = encode_result(_result())
    with pytest.raises(PacketError, match=r"version 3; this loadtwin reads versions 1, 2") as ei:
        decode_result(data[:4] + struct.pack("<H", 3) + data[6:])
    assert ei.value.reason == "version"
    with pytest.raises(ValueError, match="version 9"):
        encode_result(_result(), version=9)

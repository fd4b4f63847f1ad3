"""Fuzz the packet decoders and the service's malformed-packet accounting.

More than 10,000 hypothesis examples in total (random datagrams, datagrams with a valid header,
mutations of valid packets: truncation, extension, bit flips, NaN/inf injection, out-of-range
values, wrong magic or version) plus a seeded batch of 20,000 mutated packets. Each datagram is
judged by an independent numpy oracle; no exception other than PacketError may escape, the
reason must match the oracle, and the Service must count every bad datagram.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from loadtwin.errors import PacketError
from loadtwin.io.schema import SENSOR_CHANNELS
from loadtwin.realtime.packets import (
    RESULT_SIZE,
    RESULT_V1_SIZE,
    decode_result,
    decode_sensor,
    encode_sensor,
)
from loadtwin.realtime.service import Service
from loadtwin.realtime.stream import MALFORMED_REASONS, SensorWatchdog, SequenceTracker
from realtime_helpers import DummyPipeline

N = len(SENSOR_CHANNELS)
SIZE = 20 + 8 * N
LO = np.array([c.lo for c in SENSOR_CHANNELS])
HI = np.array([c.hi for c in SENSOR_CHANNELS])
FUZZ = settings(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
BAD_FLOATS = [
    struct.pack("<d", math.nan),
    struct.pack("<d", -math.nan),
    struct.pack("<d", math.inf),
    struct.pack("<d", -math.inf),
    b"\x01\x00\x00\x00\x00\x00\xf0\x7f",  # signalling NaN
    b"\xff\xff\xff\xff\xff\xff\xff\xff",  # negative NaN, all payload bits
]
ALWAYS_BAD = {"truncate", "extend", "nan", "range", "magic", "version"}


def oracle(data: bytes) -> str | None:
    """Expected rejection reason of a sensor datagram, or None if valid (numpy, not struct)."""
    n = len(data)
    if n < 4:
        return "size"
    if data[:4] != b"LTSP":
        return "magic"
    if n < 6:
        return "size"
    if int.from_bytes(data[4:6], "little") != 1:
        return "version"
    if n != SIZE:
        return "size"
    f = np.frombuffer(data, "<f8", offset=12)
    if not np.isfinite(f).all():
        return "nan"
    if ((f[1:] < LO) | (f[1:] > HI)).any():
        return "range"
    return None


def check_decode(data: bytes) -> str | None:
    """Decode; assert only PacketError escapes and agrees with the oracle. Returns the reason."""
    expected = oracle(data)
    try:
        pkt = decode_sensor(data)
    except PacketError as e:
        assert e.reason == expected, (e.reason, expected, data.hex())
        return e.reason
    assert expected is None, (expected, data.hex())
    f = np.frombuffer(data, "<f8", offset=12)
    assert pkt.seq == int.from_bytes(data[8:12], "little")
    assert pkt.t == f[0] and pkt.values == tuple(f[1:])
    return None


_val = st.tuples(
    *(st.floats(c.lo, c.hi, allow_nan=False, allow_infinity=False) for c in SENSOR_CHANNELS)
)
_t = st.floats(-1e9, 1e9, allow_nan=False)


def _out_of_range(k: int) -> st.SearchStrategy[float]:
    c = SENSOR_CHANNELS[k]
    below = st.floats(max_value=c.lo, exclude_max=True, allow_nan=False, allow_infinity=False)
    above = st.floats(min_value=c.hi, exclude_min=True, allow_nan=False, allow_infinity=False)
    return below | above


@st.composite
def mutated(draw: st.DrawFn) -> tuple[bytes, str]:
    """A valid packet, then one mutation (or none)."""
    data = bytearray(encode_sensor(draw(st.integers(0, 2**32 - 1)), draw(_t), draw(_val)))
    kind = draw(
        st.sampled_from(
            ["valid", "truncate", "extend", "bitflip", "nan", "range", "magic", "version", "splice"]
        )
    )
    if kind == "truncate":
        data = data[: draw(st.integers(0, SIZE - 1))]
    elif kind == "extend":
        data += draw(st.binary(min_size=1, max_size=64))
    elif kind == "bitflip":
        for bit in draw(st.lists(st.integers(0, 8 * SIZE - 1), min_size=1, max_size=8)):
            data[bit // 8] ^= 1 << (bit % 8)
    elif kind == "nan":
        k = draw(st.integers(0, N))  # 0 is t
        data[12 + 8 * k : 20 + 8 * k] = draw(st.sampled_from(BAD_FLOATS))
    elif kind == "range":
        k = draw(st.integers(0, N - 1))
        data[20 + 8 * k : 28 + 8 * k] = struct.pack("<d", draw(_out_of_range(k)))
    elif kind == "magic":
        data[:4] = draw(st.binary(min_size=4, max_size=4).filter(lambda b: b != b"LTSP"))
    elif kind == "version":
        data[4:6] = struct.pack("<H", draw(st.integers(0, 2**16 - 1).filter(lambda v: v != 1)))
    elif kind == "splice":
        at = draw(st.integers(0, SIZE))
        data[at : at + draw(st.integers(0, 16))] = draw(st.binary(max_size=16))
    return bytes(data), kind


@settings(FUZZ, max_examples=2500)
@given(data=st.binary(max_size=400))
def test_fuzz_random_bytes(data: bytes) -> None:
    check_decode(data)


@settings(FUZZ, max_examples=2000)
@given(body=st.binary(min_size=SIZE - 6, max_size=SIZE - 6))
def test_fuzz_valid_header_random_body(body: bytes) -> None:
    check_decode(b"LTSP\x01\x00" + body)


@settings(FUZZ, max_examples=3500)
@given(m=mutated())
def test_fuzz_mutated_packets(m: tuple[bytes, str]) -> None:
    data, kind = m
    reason = check_decode(data)
    if kind in ALWAYS_BAD:
        assert reason is not None
    if kind == "valid":
        assert reason is None


@settings(FUZZ, max_examples=1500)
@given(
    batch=st.lists(mutated() | st.binary(max_size=200).map(lambda b: (b, "random")), max_size=12)
)
def test_fuzz_service_counts_every_bad_packet(batch: list[tuple[bytes, str]]) -> None:
    svc = Service(DummyPipeline(), SensorWatchdog(), SequenceTracker())
    expected = dict.fromkeys(MALFORMED_REASONS, 0)
    good = 0
    for i, (data, _) in enumerate(batch):
        reason = oracle(data)
        if reason is None:
            good += 1
        else:
            expected[reason] += 1
        out = svc.handle(data, recv_time=0.001 * i)
        if reason is not None:
            assert out is None
    # release what the reordering window still holds (before any watchdog timeout)
    svc.tick(0.001 * len(batch) + svc.link.reorder_timeout)
    c = svc.counters()
    assert c.received == len(batch)
    assert dict(c.malformed) == expected
    assert c.malformed_total == len(batch) - good
    # a far sequence jump is held back until confirmed (a spoofed packet must not move the
    # reference): every well-formed packet is accepted, late, a duplicate or a rejected jump
    assert c.accepted + c.late + c.duplicate + c.rejected_jumps == good
    assert c.published == c.accepted


@settings(FUZZ, max_examples=1000)
@given(
    data=st.binary(max_size=200)
    | st.binary(min_size=86, max_size=86).map(lambda b: b"LTRS\x01\x00" + b)
)
def test_fuzz_result_decoder(data: bytes) -> None:
    try:
        r = decode_result(data)
    except PacketError as e:
        assert e.reason in MALFORMED_REASONS
    else:
        assert len(data) in (RESULT_V1_SIZE, RESULT_SIZE) and math.isfinite(r.t)


def test_seeded_batch_of_20000_mutations_through_service() -> None:
    rng = np.random.default_rng(12345)
    n = 20_000
    vals = LO + (HI - LO) * rng.random((n, N))
    svc = Service(DummyPipeline(), SensorWatchdog(), SequenceTracker())
    expected = dict.fromkeys(MALFORMED_REASONS, 0)
    good = 0
    for i in range(n):
        data = bytearray(encode_sensor(i, 0.001 * i, vals[i]))
        kind = rng.integers(0, 8)
        if kind == 1:
            data = data[: rng.integers(0, SIZE)]
        elif kind == 2:
            data += rng.bytes(int(rng.integers(1, 40)))
        elif kind == 3:
            for bit in rng.integers(0, 8 * SIZE, size=int(rng.integers(1, 4))):
                data[bit // 8] ^= 1 << int(bit % 8)
        elif kind == 4:
            k = int(rng.integers(0, N + 1))
            data[12 + 8 * k : 20 + 8 * k] = BAD_FLOATS[int(rng.integers(0, len(BAD_FLOATS)))]
        elif kind == 5:
            k = int(rng.integers(0, N))
            bad = HI[k] + 1.0 if rng.random() < 0.5 else LO[k] - 1.0
            data[20 + 8 * k : 28 + 8 * k] = struct.pack("<d", bad)
        elif kind == 6:
            data[:4] = rng.bytes(4)
        elif kind == 7:
            data[4:6] = struct.pack("<H", int(rng.integers(2, 2**16)))
        raw = bytes(data)
        reason = oracle(raw)
        assert check_decode(raw) == reason
        if reason is None:
            good += 1
        else:
            expected[reason] += 1
        svc.handle(raw, recv_time=0.001 * i)
    # release what the reordering window still holds (before any watchdog timeout)
    svc.tick(0.001 * n + svc.link.reorder_timeout)
    c = svc.counters()
    assert c.received == n
    assert dict(c.malformed) == expected
    assert c.malformed_total == n - good
    # every reason occurs, except "auth" (a service without a key checks no tag)
    assert all(expected[r] > 0 for r in MALFORMED_REASONS if r != "auth")
    # a far sequence jump is held back until confirmed (a spoofed packet must not move the
    # reference): every well-formed packet is accepted, late, a duplicate or a rejected jump
    assert c.accepted + c.late + c.duplicate + c.rejected_jumps == good

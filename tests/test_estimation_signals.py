"""Batch and streaming forms of each signal kernel compute the same numbers; the state filter
differentiates correctly with the delay it states; moving windows match a direct computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loadtwin.signals import (
    DelayLine,
    RiseLead,
    StateFilter,
    WindowStats,
    biquad_step,
    ffill,
)

DT = 1e-3


@pytest.mark.parametrize("order", [2, 4, 6])
def test_state_filter_batch_equals_stream(order):
    f = StateFilter(1.5, 1.0, DT, order)
    pre, (bp, bv, ba) = f.sections()
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(0, 1e-3, 3000)) + 0.7
    for c in (bp, bv, ba, *pre):
        z = c.state(float(x[0]))
        ys = np.array([biquad_step(c, z, float(v)) for v in x])
        np.testing.assert_array_equal(c.batch(x), ys)


@pytest.mark.parametrize("order", [2, 4])
def test_state_filter_derivatives_and_delay(order):
    """On a slow sine the outputs are the delayed position, velocity and acceleration."""
    f = StateFilter(2.0, 1.0, DT, order)
    t = np.arange(0, 20, DT)
    w = 2 * math.pi * 0.1
    x = np.sin(w * t)
    pre, (bp, bv, ba) = f.sections()
    for sec in pre:
        x = sec.batch(x, 0.0)
    d = f.delay
    k = t > 10
    g = (1 + (0.1 / 2.0) ** 2) ** (-order / 2)  # |H| of the critically damped sections
    np.testing.assert_allclose(bp.batch(x, 0.0)[k], g * np.sin(w * (t[k] - d)), atol=5e-4)
    np.testing.assert_allclose(bv.batch(x, 0.0)[k], g * w * np.cos(w * (t[k] - d)), atol=5e-4 * w)
    np.testing.assert_allclose(
        ba.batch(x, 0.0)[k], -g * w * w * np.sin(w * (t[k] - d)), atol=5e-3 * w * w
    )


def test_acceleration_noise_rolls_off_with_order():
    """Order 2's acceleration output passes white noise at gain ω²; order 4 attenuates it."""
    rng = np.random.default_rng(2)
    n = rng.normal(0, 1e-3, 20000)
    out = {}
    for order in (2, 4):
        f = StateFilter(1.5, 1.0, DT, order)
        pre, (_, _, ba) = f.sections()
        x = n
        for sec in pre:
            x = sec.batch(x, 0.0)
        out[order] = np.std(ba.batch(x, 0.0)[5000:])
    assert out[4] < out[2] / 20


def test_filter_rejects_bad_settings():
    with pytest.raises(ValueError):
        StateFilter(1.0, 1.0, DT, 3)
    with pytest.raises(ValueError):
        StateFilter(400.0, 1.0, DT)


def test_ffill_and_delay():
    x = np.array([1.0, np.nan, np.nan, 4.0, np.inf, 6.0])
    np.testing.assert_array_equal(ffill(x, 0), [1, 1, 1, 4, 4, 6])
    d = DelayLine(2)
    np.testing.assert_array_equal(d.batch(np.arange(5.0)), [0, 0, 0, 1, 2])
    # longer than the signal: the first value throughout; flags delay alike
    np.testing.assert_array_equal(DelayLine(7).batch(np.arange(1.0, 4.0)), [1, 1, 1])
    np.testing.assert_array_equal(d.batch(np.array([True, False, False])), [True, True, True])
    np.testing.assert_array_equal(d.batch(np.array([False, True, False, False])), [0, 0, 0, 1])
    ring = d.state(0.0)
    got = []
    for n, v in enumerate(np.arange(5.0)):
        ring[n % 3] = v
        got.append(ring[(n + 1) % 3])
    assert got == [0, 0, 0, 1, 2]


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=200),
    st.integers(1, 30),
    st.integers(0, 2**32 - 1),
)
def test_window_stats_stream_equals_batch_and_direct(values, window, seed):
    m = np.array(values)
    rng = np.random.default_rng(seed)
    valid = rng.random(m.size) > 0.3
    b = WindowStats(window, median=True).batch(m, valid)
    s = WindowStats(window, median=True).stream()
    for i in range(m.size):
        cnt, mean, rms, med = s.step(float(m[i]), bool(valid[i]))
        for key, v in (("count", cnt), ("mean", mean), ("rms", rms), ("median", med)):
            bv = b[key][i]
            assert (math.isnan(bv) and math.isnan(v)) or bv == pytest.approx(
                v, rel=1e-12, abs=1e-9
            ), key
        w = slice(max(0, i - window + 1), i + 1)
        sel = m[w][valid[w]]
        assert cnt == sel.size
        if sel.size:
            assert mean == pytest.approx(sel.mean(), rel=1e-9, abs=1e-6)
            assert rms == pytest.approx(np.sqrt(np.mean(sel**2)), rel=1e-9, abs=1e-6)
            assert med == pytest.approx(np.median(sel), rel=1e-12, abs=1e-12)
        else:
            assert math.isnan(mean) and math.isnan(rms)


@pytest.mark.parametrize("delay", [0.0, 0.001, 0.25])
def test_rise_lead_batch_equals_stream_and_leads_a_ramp(delay):
    """:class:`RiseLead`: batch = stream through noise, gaps and invalid runs; on a clean ramp
    τ·ṁ once 2τ of it are in, 0 where the signal falls or holds."""
    rng = np.random.default_rng(7)
    t = np.arange(4000) * DT
    ramp = np.where(t > 1.0, 200.0 * (t - 1.0), 0.0)
    m = ramp + rng.normal(0.0, 5.0, t.size)
    m[1500:1510] = np.nan
    valid = np.ones(t.size, bool)
    valid[2500:2600] = False
    lead = RiseLead(delay, DT)
    b = lead.batch(m, valid)
    s = lead.stream()
    assert np.allclose(b, [s.step(x, bool(v)) for x, v in zip(m, valid, strict=True)], atol=1e-9)
    assert (b >= 0.0).all()
    clean = lead.batch(ramp, np.ones(t.size, bool))
    h2 = 2 * lead.h
    assert clean[:1001] == pytest.approx(0.0, abs=1e-9)  # before the ramp ...
    assert clean[999 + h2 :] == pytest.approx(delay * 200.0, rel=1e-9)  # ... exact 2h into it
    assert lead.batch(-ramp, np.ones(t.size, bool)) == pytest.approx(0.0)  # falling: none
    with pytest.raises(ValueError, match="delay"):
        RiseLead(-0.1, DT)

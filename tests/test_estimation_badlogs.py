"""Bad logs get a clear error or per-sample flags, never a crash: a missing column, pressures in
bar, runs of NaN (flagged, then the estimator recovers), time that does not increase, gaps, a
different sample rate, out-of-range spikes; the same through ``update``."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from loadtwin.errors import LogFormatError
from loadtwin.estimation import ESTIMATORS, DynamicEstimator, make_estimator, preset_settings
from loadtwin.estimation.synthetic import synthetic_log


def paper_dynamic(machine="reference", **kw):
    """``dynamic`` with the paper's settings (preset ``tuerlinckx2025``) under ``kw``: these
    tests were written against the paper's configuration, which the defaults no longer are."""
    return DynamicEstimator(machine, **{**preset_settings("dynamic", "tuerlinckx2025"), **kw})


RATE = 500.0


@pytest.fixture(scope="module")
def est():
    return paper_dynamic().calibrate(synthetic_log(payload=0.0, seed=31, duration=60.0, rate=RATE))


@pytest.fixture(scope="module")
def test_df():
    return synthetic_log(payload=475.0, seed=32, duration=40.0, rate=RATE).df


def test_missing_column_is_named(est, test_df):
    with pytest.raises(LogFormatError, match="p_imp_rod"):
        est.estimate(test_df.drop(columns=["p_imp_rod"]))
    with pytest.raises(LogFormatError, match="arm_angle"):
        paper_dynamic().calibrate(test_df.drop(columns=["arm_angle"]))


def test_pressures_in_bar_are_refused(est, test_df):
    df = test_df.copy()
    for c in ("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod"):
        df[c] = df[c] / 1e5
    with pytest.raises(LogFormatError, match="bar"):
        est.estimate(df)


def test_time_that_does_not_increase(est, test_df):
    df = test_df.copy()
    t = df["t"].to_numpy().copy()
    t[1000] = t[999]
    df["t"] = t
    with pytest.raises(LogFormatError, match="does not increase") as exc:
        est.estimate(df)
    assert exc.value.row == 1000


def test_other_sample_rate_is_refused(est):
    other = synthetic_log(payload=0.0, seed=33, duration=10.0, rate=2 * RATE)
    with pytest.raises(LogFormatError, match="sample period"):
        est.estimate(other)


def test_nan_run_flags_then_recovers(est, test_df):
    ref = est.estimate(test_df)
    df = test_df.copy()
    a, b = 8000, 8200  # 0.4 s of NaN pressure
    df.loc[a:b, "p_arm_cap"] = np.nan
    df.loc[a + 50 : a + 60, "arm_angle"] = np.nan
    out = est.estimate(df)
    assert not out["valid"].iloc[a : b + 1].any()
    settle = math.ceil(est._frontend().cfg.settle)
    assert not out["valid"].iloc[b + 1 : b + settle].any()
    # later the estimate is back: valid again and close to the NaN-free run
    late = slice(b + settle + 3 * int(RATE), b + settle + 6 * int(RATE))
    assert out["valid"].iloc[late].mean() > 0.9
    np.testing.assert_allclose(
        out["payload_mass"].iloc[late], ref["payload_mass"].iloc[late], rtol=0.02
    )
    assert np.isfinite(out["payload_mass_mvrms"].iloc[-1])


def test_spikes_and_gaps_are_flagged(est, test_df):
    df = test_df.copy()
    df.loc[5000, "p_imp_rod"] = 5.0e9  # outside the schema's plausible range
    out = est.estimate(df)
    assert not out["valid"].iloc[5000]
    assert out["valid"].iloc[-100:].all()
    gap = df.drop(index=range(9000, 9100)).reset_index(drop=True)
    out = est.estimate(gap)
    assert not out["valid"].iloc[9000]
    assert out["valid"].iloc[-100:].all()


def test_all_nan_channel_does_not_crash(est, test_df):
    df = test_df.copy()
    df["pitch"] = np.nan
    out = est.estimate(df)
    assert len(out) == len(df) and not out["valid"].any()
    assert out["payload_mass"].isna().all()


@pytest.mark.parametrize("method", sorted(ESTIMATORS))
def test_stream_nan_samples(method, test_df):
    lift = dict(motion="lifts", rate=RATE, duration=40.0)
    cal = {
        "interpolation": (
            [
                synthetic_log(payload=0.0, seed=1, **lift),
                synthetic_log(payload=1016.0, seed=2, **lift),
            ],
            [0.0, 1016.0],
        ),
        "static": ([synthetic_log(payload=1016.0, seed=2, **lift)], [1016.0]),
        "dynamic": ([synthetic_log(payload=0.0, seed=31, duration=60.0, rate=RATE)], [0.0]),
    }
    e = make_estimator(method).calibrate(*cal[method])
    df = synthetic_log(payload=392.0, seed=3, **lift).df.copy()
    df.loc[3000:3100, "p_arm_cap"] = np.nan
    rows = df.to_dict("records")
    del rows[4000]["p_arm_rod"]  # a missing key counts as NaN
    stream = pd.DataFrame([e.update(r) for r in rows])
    assert len(stream) == len(df)
    batch = e.estimate(
        df.assign(p_arm_rod=[np.nan if i == 4000 else v for i, v in enumerate(df["p_arm_rod"])])
    )
    np.testing.assert_array_equal(stream["valid"].to_numpy(), batch["valid"].to_numpy())
    if method == "dynamic":
        d = e.delays_["pressure"]  # the alignment delays the pressures (and their NaN) by d
        assert not stream["valid"].iloc[3000 + d : 3101 + d].any()
    assert stream["valid"].iloc[5000:].any()  # back after the bad samples

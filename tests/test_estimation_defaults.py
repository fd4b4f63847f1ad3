"""Defaults, presets and extrapolation of the estimators (issue 14 items 1 and 5)."""

from __future__ import annotations

import numpy as np
import pytest

from loadtwin.estimation import PRESETS, make_estimator, preset_settings
from loadtwin.estimation.synthetic import synthetic_log

RATE = 200.0


def test_defaults_are_not_the_papers_and_the_papers_are_presets():
    d = make_estimator("dynamic").get_params()
    assert (d["damping"], d["latency"], d["eta"], d["friction"]) == (
        "ls",
        "identify",
        "auto",
        "auto",
    )
    assert d["extrapolate"] is True
    p = make_estimator("dynamic", preset="tuerlinckx2025").get_params()
    assert (p["damping"], p["latency"], p["eta"], p["friction"]) == (
        "ideal",
        "none",
        "machine",
        "viscous",
    )
    assert p["extrapolate"] is False
    # settings override a preset
    assert make_estimator("dynamic", preset="tuerlinckx2025", damping="none").damping == "none"
    for method, names in PRESETS.items():
        for name in names:
            est = make_estimator(method, preset=name)
            assert {k: getattr(est, k) for k in preset_settings(method, name)} == names[name]
    with pytest.raises(ValueError, match="presets: tuerlinckx2025"):
        make_estimator("dynamic", preset="nope")


def test_calibrate_command_takes_a_preset_and_refuses_an_unknown_one(tmp_path, capsys):
    from loadtwin.cli import main
    from loadtwin.io.logs import write_log

    lg = synthetic_log(payload=0.0, seed=3, duration=40.0, rate=RATE)
    p = write_log(lg.df, tmp_path / "cal.parquet", lg.metadata)
    out = tmp_path / "cal.json"
    with pytest.raises(SystemExit, match="unknown preset"):
        main(["calibrate", "dynamic", str(p), "--preset", "nope", "--out", str(out)])
    rc = main(["calibrate", "dynamic", str(p), "--preset", "tuerlinckx2025", "--out", str(out)])
    assert rc == 0 and out.exists()
    assert "dynamic calibration:" in capsys.readouterr().out  # the check is printed
    assert main(["calibrate", "dynamic", str(p)]) == 2  # --out missing: said, not a traceback


def test_outside_the_calibrated_range_estimates_are_flagged_not_dropped():
    cal = synthetic_log(payload=0.0, seed=5, duration=60.0, rate=RATE)
    test = synthetic_log(payload=300.0, seed=6, duration=60.0, rate=RATE)
    kw = {"damping": "none", "latency": "none", "eta": "machine"}
    est = make_estimator("dynamic", **kw).calibrate(cal)
    # narrow the calibrated arm range so that part of the test log lies outside it
    lo, hi = est.range_[1]
    est.range_[1] = [lo + 0.4 * (hi - lo), hi]
    est._kp = None
    out = est.estimate(test)
    ext = out["extrapolated"].to_numpy(bool)
    inside = out["valid"].to_numpy(bool) & ~ext
    assert 0.05 < ext.mean() < 0.95
    assert out["valid"].to_numpy(bool)[ext].mean() > 0.9  # still estimated
    sg = out["payload_sigma"].to_numpy(float)
    assert np.nanmedian(sg[ext]) > np.nanmedian(sg[inside])  # with a wider σ
    # the paper's way: invalid there
    est.extrapolate = False
    est.reset()
    out2 = est.estimate(test)
    assert not out2["valid"].to_numpy(bool)[ext].any()
    # streaming gives the same flags
    est.extrapolate = True
    est.reset()
    rows = [est.update(r) for r in test.sensors.iloc[:4000].to_dict("records")]
    np.testing.assert_array_equal([r["extrapolated"] for r in rows], ext[:4000])

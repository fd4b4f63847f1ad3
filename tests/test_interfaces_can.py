"""CAN: map files, the reference DBC, fusion, candump/ASC/BLF files, the virtual-bus service.

Every bus here is python-can's in-process ``virtual`` interface (no vcan, no network).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pandas as pd
import pytest

from loadtwin.cli import main
from loadtwin.errors import LogFormatError
from loadtwin.io import read_log, write_log
from loadtwin.io.can import REFERENCE_DBC, CanCodec, frame_bits, read_can_file, write_can_file
from loadtwin.io.channelmap import REFERENCE_MAPS, MapFileError, load_map, parse_map
from loadtwin.io.fusion import Fuser, OutOfOrderError
from loadtwin.io.schema import PRESSURE_NAMES, SENSOR_NAMES
from loadtwin.realtime.can_source import CanServer, open_bus, replay_can
from loadtwin.realtime.packets import Fault, Status
from loadtwin.realtime.recorder import segment_path
from loadtwin.realtime.service import PipelineResult, Service, ServiceUpdate

REF_MAP = REFERENCE_MAPS["reference-can"].read_text()


def codec() -> CanCodec:
    return CanCodec("reference", load_map("reference-can"))


def synthetic_log(n: int, dt: float, seed: int = 0) -> pd.DataFrame:
    """Random values inside every signal's range (a log of the schema)."""
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"t": np.arange(n) * dt})
    for k in SENSOR_NAMES:
        df[k] = rng.uniform(-0.6, 0.6, n)
    for k in ("acc_x", "acc_y", "acc_z"):
        df[k] = rng.uniform(-30.0, 30.0, n)
    for k in ("gyro_x", "gyro_y", "gyro_z"):
        df[k] = rng.uniform(-2.0, 2.0, n)
    for k in ("arm_angle", "implement_angle"):
        df[k] = rng.uniform(-3.0, 3.0, n)
    for k in PRESSURE_NAMES:
        df[k] = rng.uniform(-4e5, 400e5, n)
    return df


def half_steps(c: CanCodec) -> pd.Series:
    """Half a raw step of every channel [SI]: the most a round trip may be off."""
    return pd.Series({n: 0.5 * r for n, r in c.resolutions().items()})


def assert_within(a: pd.DataFrame, b: pd.DataFrame, tol: pd.Series) -> None:
    err = (a[list(SENSOR_NAMES)] - b[list(SENSOR_NAMES)]).abs().max()
    bad = err[err > tol * (1 + 1e-9)]
    assert bad.empty, f"round trip off by more than half a step: {bad.to_dict()}"


# -- map file ------------------------------------------------------------------------------


def test_reference_map_and_dbc_load() -> None:
    c = codec()
    assert set(c.resolutions()) == set(SENSOR_NAMES)
    assert c.trigger == "LT_PRESSURES"
    # a pressure the DBC declares in bar is mapped as bar and converted to Pa
    assert c.resolution("p_arm_cap") == pytest.approx(0.01e5)
    assert c.timeouts["pitch"] == pytest.approx(0.025)  # 2.5 x 10 ms cycle
    db = cantools.database.load_file(str(REFERENCE_DBC))
    for m in db.messages:  # every message names its (assumed) source
        assert "ASSUMED" in m.comment, m.name


def _line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


def test_map_wrong_unit_against_dbc_is_refused(tmp_path: Path) -> None:
    text = REF_MAP.replace(
        'signal = "ArmRodPressure"\nunit = "bar"', 'signal = "ArmRodPressure"\nunit = "kPa"'
    )
    p = tmp_path / "m.toml"
    p.write_text(text)
    with pytest.raises(MapFileError) as e:
        CanCodec("reference", load_map(p))
    msg = str(e.value)
    line = _line_of(text, 'unit = "kPa"')
    assert f"{p}:{line}" in msg
    assert "can.signal[1].unit" in msg and "bar" in msg and "kPa" in msg


def test_map_unit_of_the_wrong_kind_names_line(tmp_path: Path) -> None:
    text = REF_MAP.replace(
        'signal = "ArmCapPressure"\nunit = "bar"', 'signal = "ArmCapPressure"\nunit = "deg"'
    )
    with pytest.raises(MapFileError) as e:
        parse_map(text, "m.toml")
    assert e.value.line == _line_of(text, 'unit = "deg"')
    assert e.value.field == "can.signal[0].unit"
    assert "Pa" in str(e.value)


@pytest.mark.parametrize(
    ("old", "new", "field", "words"),
    [
        ('signal = "AccY"', 'signal = "AccQ"', "can.signal[8].signal", "not in message"),
        (
            'message = "LT_ACCEL"\nsignal = "AccZ"',
            'message = "NOPE"\nsignal = "AccZ"',
            "can.signal[9].message",
            "not in the DBC",
        ),
    ],
)
def test_map_names_a_signal_not_in_the_dbc(
    tmp_path: Path, old: str, new: str, field: str, words: str
) -> None:
    assert old in REF_MAP
    text = REF_MAP.replace(old, new)
    with pytest.raises(MapFileError) as e:
        CanCodec("reference", parse_map(text, "m.toml"))
    assert e.value.field == field and words in str(e.value)
    assert e.value.line is not None


def test_map_every_channel_once() -> None:
    text = REF_MAP.replace('channel = "gyro_z"', 'channel = "gyro_y"')
    with pytest.raises(MapFileError, match="mapped twice"):
        parse_map(text, "m.toml")


# -- codec, bus load -------------------------------------------------------------------------


def test_encode_decode_within_half_a_step() -> None:
    c = codec()
    df = synthetic_log(200, 0.01)
    tol = half_steps(c)
    for i in range(len(df)):
        row = df.iloc[i].to_dict()
        for name in c.messages:
            data = c.encode(name, row)
            assert data is not None
            fid, ext = c.frame_id(name)
            dec = c.decode(fid, ext, data)
            assert dec is not None and dec[0] == name
            for ch, v in dec[1].items():
                assert abs(v - row[ch]) <= tol[ch] * (1 + 1e-9), (ch, v, row[ch])


def test_not_available_code_decodes_to_nan() -> None:
    c = codec()
    row = synthetic_log(1, 0.01).iloc[0].to_dict()
    row["p_arm_rod"] = math.nan  # J1939 message: sent as the not-available code
    data = c.encode("LT_PRESSURES", row)
    assert data is not None and data[2:4] == b"\xff\xff"
    vals = c.decode(*c.frame_id("LT_PRESSURES"), data)[1]  # type: ignore[index]
    assert math.isnan(vals["p_arm_rod"]) and math.isfinite(vals["p_arm_cap"])
    row["arm_angle"] = math.nan  # CANopen message: not sent at all
    assert c.encode("ARM_TPDO1", row) is None


def test_bus_load_of_the_reference_kit() -> None:
    # CAN 2.0: 29-bit id, 8 bytes: 131 bits nominal, 160 with worst-case stuffing
    assert frame_bits(8, True, stuffing=False) == 131
    assert frame_bits(8, True, stuffing=True) == 160
    assert frame_bits(8, False, stuffing=False) == 111
    assert frame_bits(0, False, stuffing=True) == 47 + 8
    bl = codec().bus_load(250_000)
    p = next(m for m in bl.messages if m.name == "LT_PRESSURES")
    assert p.rate_hz == 1000.0
    # 1 kHz of four pressures is about half of a 250 kbit/s bus
    assert p.load[0] == pytest.approx(1000 * 131 / 250_000)
    assert 0.45 < p.load[0] < 0.55
    assert bl.total[0] == pytest.approx(sum(m.load[0] for m in bl.messages))
    assert codec().bus_load(500_000).total[0] == pytest.approx(bl.total[0] / 2)


def test_docs_figures_are_current() -> None:
    """docs/interfaces.md quotes the bus load and resolutions as `loadtwin log busload` prints
    them (regenerate with ``loadtwin log busload --docs docs/interfaces.md``)."""
    from loadtwin.commands.log import busload_text, machine_noise

    doc = (Path(__file__).parents[1] / "docs" / "interfaces.md").read_text()
    block = doc.split("<!-- can-figures:start -->\n", 1)[1].split("\n<!-- can-figures:end -->")[0]
    assert block == busload_text(codec(), [500_000, 250_000], machine_noise("reference"))


# -- fusion ----------------------------------------------------------------------------------


def _timeouts(v: float) -> dict[str, float]:
    return dict.fromkeys(SENSOR_NAMES, v)


def test_fusion_multi_rate_latency_and_stale() -> None:
    """Pressures at 1 kHz trigger samples; the IMU at 100 Hz is held, its age is the latency;
    when the IMU stops, its channels turn stale (NaN, flagged) after the timeout."""
    imu = ("pitch", "roll", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")
    rest = ("axle_roll", "arm_angle", "implement_angle")
    to = _timeouts(0.025)
    to.update(dict.fromkeys(PRESSURE_NAMES, 0.0025))
    f = Fuser("P", to, strict=True)
    out = []
    for i in range(200):
        t = i * 1e-3
        if i % 10 == 0 and i < 100:
            f.update(t, "IMU", {n: float(i) for n in imu})
        if i % 10 == 0:
            f.update(t, "REST", dict.fromkeys(rest, 0.1))
        s = f.update(t, "P", dict.fromkeys(PRESSURE_NAMES, 1e6))
        assert s is not None
        out.append(s)
    k_pitch = SENSOR_NAMES.index("pitch")
    k_p = SENSOR_NAMES.index("p_arm_cap")
    for i, s in enumerate(out[:100]):
        assert s.faults == 0
        assert s.latency[k_pitch] == pytest.approx((i % 10) * 1e-3)
        assert s.latency[k_p] == 0.0
        assert s.values[k_pitch] == float(i - i % 10)
    # last IMU frame at 90 ms; stale once older than 25 ms: from 116 ms on (115 ms, exactly
    # at the timeout, is left to the float rounding)
    for i, s in enumerate(out[100:], start=100):
        if i == 115:
            continue
        stale = i > 115
        assert set(s.fault_names()) == (set(imu) if stale else set()), i
        assert math.isnan(s.values[k_pitch]) == stale


def test_fusion_missing_signal_and_out_of_order() -> None:
    f = Fuser("P", _timeouts(1.0), strict=False)
    s = f.update(0.0, "P", dict.fromkeys(PRESSURE_NAMES, 1e6))
    assert s is not None and set(s.fault_names()) == set(SENSOR_NAMES) - set(PRESSURE_NAMES)
    assert math.isnan(s.latency[0])
    assert f.update(0.5, "X", {"pitch": 0.1}) is None
    assert f.update(0.4, "P", dict.fromkeys(PRESSURE_NAMES, 1e6)) is None  # dropped
    assert f.out_of_order == 1
    live = Fuser("P", _timeouts(1.0), strict=False, restart_after=1.0)
    live.update(5.0, "X", {"pitch": 0.1})
    assert live.update(4.5, "P", {}) is None and live.out_of_order == 1  # late
    s2 = live.update(0.0, "P", dict.fromkeys(PRESSURE_NAMES, 1e6))  # a replay started again
    assert s2 is not None and live.restarts == 1 and math.isnan(s2.values[0])
    strict = Fuser("P", _timeouts(1.0), strict=True)
    strict.update(0.5, "X", {"pitch": 0.1})
    with pytest.raises(OutOfOrderError, match="out of order"):
        strict.update(0.4, "P", {})


# -- files -----------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_log_to_can_file_to_log(tmp_path: Path, suffix: str) -> None:
    """log -> candump/ASC/BLF -> log, equal within half a raw step; at 1 kHz the 100 Hz
    messages hold the row they were sent with."""
    c = codec()
    df = synthetic_log(400, 1e-3)
    path = tmp_path / f"run{suffix}"
    assert write_can_file(df, path, c) == 400 + 6 * 40
    back, st = read_can_file(path, c)
    assert len(back) == 400 and st.faulted_samples == 0
    tol = half_steps(c)
    np.testing.assert_allclose(back["t"], df["t"], atol=1e-6)  # candump/ASC: 1 us
    held = df.copy()
    slow = [n for n in SENSOR_NAMES if n not in PRESSURE_NAMES]
    held[slow] = df[slow].iloc[(np.arange(400) // 10) * 10].to_numpy()
    assert_within(back, held, tol)
    k = SENSOR_NAMES.index("pitch")
    assert st.latency_max["pitch"] == pytest.approx(9e-3, abs=2e-6) and k == 0
    assert st.latency_max["p_arm_cap"] == 0.0


@pytest.mark.parametrize("writer", ["CanutilsLogWriter", "ASCWriter", "BLFWriter"])
def test_files_of_python_can_writers_and_cantools_encoder_read_back(
    tmp_path: Path, writer: str
) -> None:
    """Frames encoded by cantools' own encoder and written by python-can's own writer (not
    loadtwin's exporter) decode to the physical values, within half a step."""
    db = cantools.database.load_file(str(REFERENCE_DBC))
    c = codec()
    suffix = {"CanutilsLogWriter": ".log", "ASCWriter": ".asc", "BLFWriter": ".blf"}[writer]
    path = tmp_path / f"kit{suffix}"
    w = getattr(can, writer)(path)
    rng = np.random.default_rng(3)
    rows = []
    for i in range(50):
        t = 100.0 + i * 0.01
        bar = rng.uniform(0, 300, 4)
        deg = rng.uniform(-20, 20, 4)
        phys = {
            "SSI_CHASSIS": {"PitchAngle": deg[0], "RollAngle": deg[1]},
            "SSI_AXLE": {"AxlePitchAngle": 0.0, "AxleRollAngle": deg[2]},
            "ARI_CHASSIS": {"PitchRate": 5.0, "RollRate": -3.0, "YawRate": deg[3]},
            "LT_ACCEL": {"AccX": 0.5, "AccY": -0.25, "AccZ": 9.81},
            "ARM_TPDO1": {"ArmSlope": 30.0 + deg[0]},
            "IMP_TPDO1": {"ImpSlope": -40.0 + deg[1]},
            "LT_PRESSURES": dict(
                zip(
                    ("ArmCapPressure", "ArmRodPressure", "ImpCapPressure", "ImpRodPressure"),
                    bar,
                    strict=True,
                )
            ),
        }
        for name, sig in phys.items():  # pressures last in the row
            m = db.get_message_by_name(name)
            w.on_message_received(
                can.Message(
                    timestamp=t + 1e-4 * (name == "LT_PRESSURES"),
                    arbitration_id=m.frame_id,
                    is_extended_id=m.is_extended_frame,
                    data=db.encode_message(name, sig),
                )
            )
        rows.append(phys)
    w.stop()
    back, _ = read_can_file(path, c)
    assert len(back) == 50
    tol = half_steps(c)
    rad = math.pi / 180
    for i, phys in enumerate(rows):
        r = back.iloc[i]
        assert (
            abs(r["p_imp_cap"] - 1e5 * phys["LT_PRESSURES"]["ImpCapPressure"]) <= tol["p_imp_cap"]
        )
        assert abs(r["pitch"] - rad * phys["SSI_CHASSIS"]["PitchAngle"]) <= tol["pitch"] * 1.001
        assert abs(r["gyro_x"] - rad * -3.0) <= tol["gyro_x"]
        assert abs(r["arm_angle"] - rad * phys["ARM_TPDO1"]["ArmSlope"]) <= tol["arm_angle"] * 1.001


def test_can_file_missing_signal_and_out_of_order_are_errors(tmp_path: Path) -> None:
    c = codec()
    df = synthetic_log(50, 0.01)
    good = tmp_path / "good.log"
    write_can_file(df, good, c)
    lines = good.read_text().splitlines()
    axle_id = f"{c.frame_id('SSI_AXLE')[0]:08X}"
    no_axle = tmp_path / "no_axle.log"
    no_axle.write_text("\n".join(ln for ln in lines if f" {axle_id}#" not in ln) + "\n")
    with pytest.raises(LogFormatError, match=r"SSI_AXLE .*axle_roll.* never appears") as e:
        read_can_file(no_axle, c)
    assert e.value.field == "axle_roll" and str(no_axle) in str(e.value)
    swapped = lines[:]
    swapped[20], swapped[30] = swapped[30], swapped[20]
    bad = tmp_path / "swapped.log"
    bad.write_text("\n".join(swapped) + "\n")
    with pytest.raises(LogFormatError, match="out of order") as e2:
        read_can_file(bad, c)
    assert "frame 22" in str(e2.value)


def test_cli_import_export_candump(tmp_path: Path) -> None:
    df = synthetic_log(100, 0.01)
    write_log(df, tmp_path / "a.parquet")
    assert (
        main(
            [
                "log",
                "export",
                str(tmp_path / "a.parquet"),
                "--format",
                "candump",
                "--out",
                str(tmp_path / "a.log"),
            ]
        )
        == 0
    )
    assert (
        main(["log", "import", str(tmp_path / "a.log"), "--out", str(tmp_path / "b.parquet")]) == 0
    )
    back = read_log(tmp_path / "b.parquet")
    assert back.metadata["import_kind"] == "can"
    assert_within(back.df, df, half_steps(codec()))


# -- the service on a virtual bus ------------------------------------------------------------


class Recording:
    """A pipeline stub that records what it was given (for the fault tests)."""

    def __init__(self) -> None:
        self.samples: list[dict[str, float]] = []

    def process(self, sample: Any) -> PipelineResult:
        self.samples.append(dict(sample))
        return PipelineResult(
            payload_mass=100.0,
            payload_mvrms=100.0,
            payload_sigma=1.0,
            valid=True,
            min_margin=1.0,
            allowable_kg=500.0,
            cog=(0.0, 0.0, 1.0),
            status="ok",
        )


@pytest.fixture
def bus_name(request: pytest.FixtureRequest) -> str:
    return f"loadtwin-test-{request.node.name}-{time.monotonic_ns()}"


def serve_can(service: Service, channel: str) -> tuple[CanServer, list[ServiceUpdate]]:
    got: list[ServiceUpdate] = []
    srv = CanServer(service, open_bus("virtual", channel), codec(), on_result=got.append)
    return srv.start(), got


def wait_for(pred: Any, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not pred() and time.monotonic() < end:
        time.sleep(0.01)
    assert pred(), "timed out"


def test_virtual_bus_signal_missing_from_the_bus_is_a_flagged_fault(bus_name: str) -> None:
    """The axle inclinometer never sends: every result is unknown, STALE, axle_roll flagged,
    and the pipeline sees NaN there (not a made-up value)."""
    pipe = Recording()
    srv, got = serve_can(Service(pipe), bus_name)
    c = codec()
    tx = open_bus("virtual", bus_name)
    try:
        df = synthetic_log(30, 0.01)
        axle = c.frame_id("SSI_AXLE")
        for _, t, name, data in c.frames(df):
            if c.frame_id(name) != axle:
                fid, ext = c.frame_id(name)
                tx.send(can.Message(timestamp=t, arbitration_id=fid, is_extended_id=ext, data=data))
        wait_for(lambda: len(got) >= 30)
    finally:
        tx.shutdown()
        srv.stop()
    for u in got:
        assert u.result.status is Status.UNKNOWN
        assert Fault.STALE in u.result.faults
        assert u.result.faulted_channels() == ("axle_roll",)
    assert all(math.isnan(s["axle_roll"]) for s in pipe.samples)
    assert all(math.isfinite(s["pitch"]) for s in pipe.samples)


def test_virtual_bus_out_of_order_frames_dropped_and_counted(bus_name: str) -> None:
    pipe = Recording()
    srv, got = serve_can(Service(pipe), bus_name)
    c = codec()
    tx = open_bus("virtual", bus_name)
    try:
        frames = list(c.frames(synthetic_log(20, 0.01)))
        frames.insert(46, frames.pop(40))  # one frame of row 5 arrives among those of row 6
        for _, t, name, data in frames:
            fid, ext = c.frame_id(name)
            tx.send(can.Message(timestamp=t, arbitration_id=fid, is_extended_id=ext, data=data))
        wait_for(lambda: srv.frames >= len(frames))
    finally:
        tx.shutdown()
        srv.stop()
    assert srv.out_of_order == 1
    assert srv.samples == len(got) <= 20


def test_virtual_bus_silence_turns_stale(bus_name: str) -> None:
    svc = Service(Recording())
    srv, got = serve_can(svc, bus_name)
    tx = open_bus("virtual", bus_name)
    try:
        replay_can(synthetic_log(10, 0.01), tx, codec(), speed=0)
        wait_for(lambda: any(u.result.is_tick for u in got), timeout=5.0)
    finally:
        tx.shutdown()
        srv.stop()
    tick = next(u for u in got if u.result.is_tick)
    assert tick.result.status is Status.UNKNOWN and Fault.STALE in tick.result.faults


# -- CAN replay into the real service == UDP replay ------------------------------------------


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    pytest.importorskip("mujoco")
    from loadtwin.estimation import make_estimator
    from loadtwin.machine import load_machine
    from loadtwin.twin import simulate

    d = tmp_path_factory.mktemp("can")
    m = load_machine()
    cal = simulate("calibration", m, seed=0, duration=30.0)
    make_estimator("dynamic", m).calibrate(cal.df, 0.0).save(d / "cal.json")
    run = simulate("tuerlinckx2025", m, seed=1, duration=4.0)
    df = run.df.iloc[::10].reset_index(drop=True)  # 100 Hz: every DBC message every row
    write_log(df, d / "run100.parquet")
    return {"machine": m, "cal": d / "cal.json", "log": d / "run100.parquet", "df": df}


def _service(twin_run: dict[str, Any]) -> Service:
    from loadtwin.commands.serve import load_estimator
    from loadtwin.realtime.pipeline import AssessmentPipeline
    from loadtwin.realtime.stream import SensorWatchdog

    m = twin_run["machine"]
    pipe = AssessmentPipeline(m, load_estimator(twin_run["cal"], m))
    # a fast replay is not a frozen sensor: freeze checks off, a generous silence timeout
    return Service(pipe, SensorWatchdog(timeout=5.0, freeze_times=dict.fromkeys(SENSOR_NAMES)))


def _udp_results(twin_run: dict[str, Any], df: pd.DataFrame) -> list[Any]:
    """The log replayed as UDP sensor packets (the replay's own encoder) into the service."""
    from loadtwin.realtime.replay import replay

    svc = _service(twin_run)
    out: list[Any] = []

    def send(data: bytes) -> None:
        r = svc.handle(data, time.monotonic())
        if r is not None:
            out.append(svc.last_update)

    replay(df, speed=0, send=send)
    return out


def _fields(updates: list[Any]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "t": [u.result.t for u in updates],
            "payload_mass": [u.result.payload_mass for u in updates],
            "payload_sigma": [u.result.payload_sigma for u in updates],
            "min_margin": [u.result.min_margin for u in updates],
            "allowable_kg": [u.result.allowable_kg for u in updates],
            "cog_x": [u.result.cog[0] for u in updates],
            "status": [int(u.result.status) for u in updates],
            "faults": [int(u.result.faults) for u in updates],
        }
    )


def test_can_replay_equals_udp_replay(twin_run: dict[str, Any], bus_name: str) -> None:
    """The twin log replayed as CAN frames on a virtual bus into the service gives the results
    of the same log replayed as UDP packets: identical to UDP replay of the log quantized to
    the DBC's resolution, and off the unquantized replay by no more than the estimator's
    sensitivity to one raw step."""
    df = twin_run["df"]
    c = codec()
    svc = _service(twin_run)
    got: list[ServiceUpdate] = []
    srv = CanServer(svc, open_bus("virtual", bus_name), c, on_result=got.append).start()
    tx = open_bus("virtual", bus_name)
    try:
        st = replay_can(df, tx, c, speed=0)
        wait_for(lambda: len(got) >= len(df), timeout=60.0)
    finally:
        tx.shutdown()
        srv.stop()
    assert st.frames == 7 * len(df) and st.send_errors == 0
    assert srv.faulted_samples == 0 and srv.out_of_order == 0
    can_res = _fields(got)
    # the same log, quantized as the DBC does, as UDP packets: bit for bit the same results
    decoded = pd.DataFrame([u.sensor.as_dict() for u in got if u.sensor is not None])
    assert_within(decoded, df, half_steps(c))
    q_res = _fields(_udp_results(twin_run, decoded))
    pd.testing.assert_frame_equal(can_res, q_res)
    # against the unquantized log: the payload differs by what one raw step makes
    u_res = _fields(_udp_results(twin_run, df))
    assert len(u_res) == len(can_res)
    np.testing.assert_allclose(can_res["t"], u_res["t"], atol=1e-9)
    ok = np.isfinite(u_res["payload_mass"]) & np.isfinite(can_res["payload_mass"])
    assert ok.mean() > 0.5
    # the same size of error on another grid (each channel rounded to the DBC's step, offset
    # by half a step): the payload moves by as much, so the CAN difference is the quantization
    shifted = df.copy()
    for n in SENSOR_NAMES:
        r = c.resolution(n)
        shifted[n] = (np.floor(df[n] / r) + 0.5) * r
    s_res = _fields(_udp_results(twin_run, shifted))
    other = np.nanmax(np.abs(s_res["payload_mass"] - u_res["payload_mass"]))
    diff = np.nanmax(np.abs(can_res["payload_mass"] - u_res["payload_mass"]))
    payload = np.nanmax(np.abs(u_res["payload_mass"]))
    print(f"payload {payload:.1f} kg; CAN vs UDP {diff:.4f} kg; other grid {other:.4f} kg")
    assert 0 < diff <= 2.0 * other, (diff, other)
    assert diff <= 1e-3 * payload
    assert (can_res["status"] == u_res["status"]).mean() > 0.95


def test_cli_replay_on_a_virtual_bus(
    twin_run: dict[str, Any], bus_name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """``loadtwin replay LOG --can-interface virtual`` sends the frames and prints the load."""
    rx = open_bus("virtual", bus_name)
    n = [0]
    stop = threading.Event()

    def count() -> None:
        while not stop.is_set():
            if rx.recv(0.05) is not None:
                n[0] += 1

    th = threading.Thread(target=count, daemon=True)
    th.start()
    try:
        code = main(
            [
                "replay",
                str(twin_run["log"]),
                "--can-interface",
                "virtual",
                "--can-channel",
                bus_name,
                "--speed",
                "0",
            ]
        )
        wait_for(lambda: n[0] >= 7 * len(twin_run["df"]), timeout=10.0)
    finally:
        stop.set()
        th.join(2.0)
        rx.shutdown()
    assert code == 0
    err = capsys.readouterr().err
    assert "CAN bus load at 500 kbit/s" in err and "sent" in err


def test_serve_reads_a_virtual_bus(twin_run: dict[str, Any], bus_name: str) -> None:
    from loadtwin.commands.serve import load_estimator, start_service
    from loadtwin.realtime.can_source import CanInput

    m = twin_run["machine"]
    with start_service(
        m, load_estimator(twin_run["cal"], m), http=None, can=CanInput("virtual", bus_name)
    ) as s:
        assert isinstance(s.server, CanServer)
        with pytest.raises(AttributeError, match="CAN"):
            _ = s.udp_address
        tx = open_bus("virtual", bus_name)
        try:
            replay_can(twin_run["df"].iloc[:50], tx, codec(), speed=0)
            wait_for(lambda: s.service.counters().published >= 50)
        finally:
            tx.shutdown()
    assert s.service.counters().accepted == 50


def test_cli_serve_on_a_virtual_bus_records_foxglove_transforms(
    twin_run: dict[str, Any], bus_name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``loadtwin serve --can-interface virtual`` and ``loadtwin replay --can-interface virtual``
    in one process; the recording has the chassis attitude as ``foxglove.FrameTransform``."""
    import json

    from mcap.reader import make_reader

    rec = tmp_path / "run.mcap"
    codes: list[int] = []
    argv = [
        "serve",
        "--calibration",
        str(twin_run["cal"]),
        "--can-interface",
        "virtual",
        "--can-channel",
        bus_name,
        "--no-display",
        "--record",
        str(rec),
        "--duration",
        "4",
    ]
    th = threading.Thread(target=lambda: codes.append(main(argv)))
    th.start()
    time.sleep(1.5)  # the service opens its bus
    n = 100
    write_log(twin_run["df"].iloc[:n], tmp_path / "short.parquet")
    rc = main(
        [
            "replay",
            str(tmp_path / "short.parquet"),
            "--can-interface",
            "virtual",
            "--can-channel",
            bus_name,
            "--speed",
            "0",
        ]
    )
    th.join(10.0)
    assert rc == 0 and codes == [0]
    out = capsys.readouterr().out
    assert "sensors from CAN virtual:" in out and "CAN bus load at 500 kbit/s" in out
    assert f"samples {n} (0 with a sensor fault)" in out
    # serve records in segments: the first one, closed at exit
    with open(segment_path(rec, 0), "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schemas["/loadtwin/tf"] == "foxglove.FrameTransform"
        tfs = [
            json.loads(m.data) for _, c, m in reader.iter_messages() if c.topic == "/loadtwin/tf"
        ]
    # the scene's attitude at 50 Hz (the recorder's tf_period_s), not at the sensor rate
    rate = 1.0 / float(np.median(np.diff(twin_run["df"]["t"].to_numpy())))
    per = 0.02 * rate  # samples per transform
    assert n / (per + 1) - 1 <= len(tfs) <= n / per + 1, (len(tfs), n)
    q = tfs[0]["rotation"]
    df = twin_run["df"]
    assert abs(np.linalg.norm([q["x"], q["y"], q["z"], q["w"]]) - 1) < 1e-12
    assert tfs[0]["parent_frame_id"] == "world" and tfs[0]["child_frame_id"] == "chassis"
    # roll and pitch back from the quaternion (ZYX, yaw 0) within half a DBC step
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    res = codec().resolutions()
    assert abs(roll - df["roll"].iloc[0]) <= 0.5 * res["roll"] * 1.001
    assert abs(pitch - df["pitch"].iloc[0]) <= 0.5 * res["pitch"] * 1.001

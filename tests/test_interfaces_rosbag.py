"""ROS 2 bags: export with standard types, import with a map, bags of rosbags' own Writer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from loadtwin.cli import main
from loadtwin.errors import LogFormatError
from loadtwin.io import read_log, write_log
from loadtwin.io.channelmap import REFERENCE_MAPS, MapFileError, load_map, parse_map
from loadtwin.io.rosbag import EXPORT_TOPICS, read_bag, write_bag
from loadtwin.io.schema import PRESSURE_NAMES, SENSOR_NAMES

REF_ROS = REFERENCE_MAPS["reference-ros"].read_text()


def synthetic_log(n: int, dt: float, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"t": 0.25 + np.arange(n) * dt})
    for k in SENSOR_NAMES:
        df[k] = rng.uniform(-0.6, 0.6, n)
    for k in ("acc_x", "acc_y", "acc_z"):
        df[k] = rng.uniform(-30.0, 30.0, n)
    for k in PRESSURE_NAMES:
        df[k] = rng.uniform(0.0, 300e5, n)
    return df


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_log_to_bag_to_log(tmp_path: Path, storage: str) -> None:
    """log -> rosbag2 -> log: float64 fields, so equal to rounding (the attitude goes through
    a quaternion: 1e-12 rad); time to the nanosecond of a ROS time."""
    df = synthetic_log(150, 0.01)
    bag = tmp_path / f"run_{storage}"
    assert write_bag(df, bag, storage=storage) == 7 * 150
    back, st = read_bag(bag, load_map("reference-ros"))
    assert len(back) == 150 and st.faulted_samples == 0
    np.testing.assert_allclose(back["t"], df["t"], rtol=0, atol=1e-9)
    for n in SENSOR_NAMES:
        atol = 1e-12 if n in ("pitch", "roll") else 0.0
        np.testing.assert_allclose(back[n], df[n], rtol=1e-15, atol=atol, err_msg=n)


def test_exported_mcap_has_standard_ros2_schemas(tmp_path: Path) -> None:
    """The MCAP storage carries ros2msg schemas of the standard types (what Foxglove reads)."""
    from mcap.reader import make_reader

    bag = tmp_path / "m"
    write_bag(synthetic_log(5, 0.01), bag, storage="mcap")
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert set(EXPORT_TOPICS) <= set(topics)
    for topic, typ in EXPORT_TOPICS.items():
        assert topics[topic].name == typ and topics[topic].encoding == "ros2msg"
    assert all(c.message_encoding == "cdr" for c in summary.channels.values())


MAP_OTHER = (
    """
# a robot's own topics: IMU at 100 Hz, pressures at 500 Hz, axle roll in degrees
[ros]
sample_on = "/hyd/p_rod_imp"

[[ros.field]]
channel = "pitch"
topic = "/imu/data"
type = "sensor_msgs/msg/Imu"
field = "orientation.pitch"
unit = "rad"

[[ros.field]]
channel = "roll"
topic = "/imu/data"
type = "sensor_msgs/msg/Imu"
field = "orientation.roll"
unit = "rad"
"""
    + "".join(
        f"""
[[ros.field]]
channel = "{ch}"
topic = "/imu/data"
type = "sensor_msgs/msg/Imu"
field = "{f}"
unit = "{u}"
"""
        for ch, f, u in [
            ("acc_x", "linear_acceleration.x", "m/s^2"),
            ("acc_y", "linear_acceleration.y", "m/s^2"),
            ("acc_z", "linear_acceleration.z", "m/s^2"),
            ("gyro_x", "angular_velocity.x", "rad/s"),
            ("gyro_y", "angular_velocity.y", "rad/s"),
            ("gyro_z", "angular_velocity.z", "rad/s"),
        ]
    )
    + """
[[ros.field]]
channel = "axle_roll"
topic = "/axle/roll_deg"
type = "std_msgs/msg/Float64"
field = "data"
unit = "deg"

[[ros.field]]
channel = "arm_angle"
topic = "/joint_states"
type = "sensor_msgs/msg/JointState"
field = "position"
joint = "boom"
unit = "rad"

[[ros.field]]
channel = "implement_angle"
topic = "/joint_states"
type = "sensor_msgs/msg/JointState"
field = "position"
joint = "bucket"
unit = "rad"
"""
    + "".join(
        f"""
[[ros.field]]
channel = "{ch}"
topic = "/hyd/{t}"
type = "sensor_msgs/msg/FluidPressure"
field = "fluid_pressure"
unit = "Pa"
"""
        for ch, t in [
            ("p_arm_cap", "p_cap_arm"),
            ("p_arm_rod", "p_rod_arm"),
            ("p_imp_cap", "p_cap_imp"),
            ("p_imp_rod", "p_rod_imp"),
        ]
    )
)


def _write_robot_bag(
    path: Path, storage: str, *, n_imu: int = 20, drop: str | None = None, jump: int | None = None
) -> None:
    """A bag written with rosbags' own Writer and message classes (not loadtwin's exporter)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Quat, Vec = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3

    def hdr(ns: int) -> object:
        if jump is not None and ns >= 1_000_000_000 + jump * 2_000_000:
            ns -= 50_000_000  # the sensors' clock steps back 50 ms; the bag's does not
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base_link")

    topics = {
        "/imu/data": "sensor_msgs/msg/Imu",
        "/axle/roll_deg": "std_msgs/msg/Float64",
        "/joint_states": "sensor_msgs/msg/JointState",
        **{
            f"/hyd/{t}": "sensor_msgs/msg/FluidPressure"
            for t in ("p_cap_arm", "p_rod_arm", "p_cap_imp", "p_rod_imp")
        },
    }
    if drop:
        topics.pop(drop)
    half = math.sqrt(0.5)
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(t, typ, typestore=ts) for t, typ in topics.items()}

        def put(topic: str, ns: int, msg: object) -> None:
            if topic in conns:
                w.write(conns[topic], ns, ts.serialize_cdr(msg, topics[topic]))

        for i in range(n_imu * 5):  # 500 Hz
            ns = 1_000_000_000 + i * 2_000_000
            if i % 5 == 0:  # 100 Hz: IMU pitched 0.1 rad nose-down, joints, axle
                j = i // 5
                q = Quat(x=0.0, y=math.sin(0.05), z=0.0, w=math.cos(0.05))
                put(
                    "/imu/data",
                    ns,
                    T["sensor_msgs/msg/Imu"](
                        header=hdr(ns),
                        orientation=q,
                        orientation_covariance=np.zeros(9),
                        angular_velocity=Vec(x=0.01 * j, y=0.0, z=-0.02),
                        angular_velocity_covariance=np.zeros(9),
                        linear_acceleration=Vec(x=0.98, y=0.0, z=9.76),
                        linear_acceleration_covariance=np.zeros(9),
                    ),
                )
                put("/axle/roll_deg", ns, T["std_msgs/msg/Float64"](data=2.0))
                put(
                    "/joint_states",
                    ns,
                    T["sensor_msgs/msg/JointState"](
                        header=hdr(ns),
                        name=["bucket", "boom", "wheel"],
                        position=np.array([-half, 0.3 + 0.001 * j, 5.0]),
                        velocity=np.zeros(3),
                        effort=np.zeros(3),
                    ),
                )
            for k, t in enumerate(("p_cap_arm", "p_rod_arm", "p_cap_imp", "p_rod_imp")):
                put(
                    f"/hyd/{t}",
                    ns,
                    T["sensor_msgs/msg/FluidPressure"](
                        header=hdr(ns), fluid_pressure=1e6 * (k + 1) + i, variance=0.0
                    ),
                )


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_bag_of_rosbags_writer_reads_back(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "robot"
    _write_robot_bag(bag, storage)
    df, st = read_bag(bag, parse_map(MAP_OTHER, "robot.toml"))
    assert len(df) == 100  # one sample per 500 Hz pressure message
    assert st.faulted_samples == 0
    np.testing.assert_allclose(df["t"], 1.0 + 0.002 * np.arange(100), atol=1e-9)
    np.testing.assert_allclose(df["pitch"], 0.1, atol=1e-12)  # positive = nose-down
    np.testing.assert_allclose(df["roll"], 0.0, atol=1e-12)
    np.testing.assert_allclose(df["axle_roll"], math.radians(2.0), rtol=1e-15)
    np.testing.assert_allclose(df["acc_z"], 9.76)
    np.testing.assert_allclose(df["arm_angle"], 0.3 + 0.001 * (np.arange(100) // 5))
    np.testing.assert_allclose(df["implement_angle"], -math.sqrt(0.5))
    np.testing.assert_allclose(df["p_imp_rod"], 4e6 + np.arange(100))
    # the 100 Hz IMU is held between its messages: its age at each sample is the latency
    assert st.latency_max["gyro_x"] == pytest.approx(0.008, abs=1e-9)
    assert st.latency_max["p_arm_cap"] == 0.0


def test_bag_without_a_mapped_topic_is_an_error(tmp_path: Path) -> None:
    bag = tmp_path / "robot"
    _write_robot_bag(bag, "sqlite3", drop="/axle/roll_deg")
    with pytest.raises(LogFormatError) as e:
        read_bag(bag, parse_map(MAP_OTHER, "robot.toml"))
    msg = str(e.value)
    assert "/axle/roll_deg" in msg and "axle_roll" in msg and "/imu/data" in msg
    assert e.value.field == "axle_roll"


def test_ros_map_wrong_unit_is_refused() -> None:
    text = REF_ROS.replace(
        'field = "fluid_pressure"\nunit = "Pa"', 'field = "fluid_pressure"\nunit = "bar"', 1
    )
    cm = parse_map(text, "ros.toml")  # bar is a pressure unit: the map alone is fine
    with pytest.raises(MapFileError) as e:
        read_bag("unused", cm)
    assert "FluidPressure" in str(e.value) and "Pa" in str(e.value) and "'bar'" in str(e.value)
    assert e.value.field == "ros.field[11].unit"
    want = next(i for i, ln in enumerate(text.splitlines(), 1) if ln == 'unit = "bar"')
    assert e.value.line == want


def test_bag_messages_out_of_order_are_an_error(tmp_path: Path) -> None:
    """Header stamps going back in time (a sensor clock step) name the message."""
    bag = tmp_path / "jump"
    _write_robot_bag(bag, "sqlite3", jump=52)
    with pytest.raises(LogFormatError, match=r"message \d+ \(/\S+, stamp .*out of order") as e:
        read_bag(bag, parse_map(MAP_OTHER, "robot.toml"))
    assert str(bag) in str(e.value)


def test_cli_export_import_mcap(tmp_path: Path) -> None:
    df = synthetic_log(40, 0.01)
    write_log(df, tmp_path / "a.parquet")
    assert (
        main(
            [
                "log",
                "export",
                str(tmp_path / "a.parquet"),
                "--format",
                "mcap",
                "--out",
                str(tmp_path / "bag"),
            ]
        )
        == 0
    )
    assert main(["log", "import", str(tmp_path / "bag"), "--out", str(tmp_path / "b.parquet")]) == 0
    back = read_log(tmp_path / "b.parquet")
    assert back.metadata["import_kind"] == "rosbag2"
    np.testing.assert_allclose(back.df["p_arm_cap"], df["p_arm_cap"])

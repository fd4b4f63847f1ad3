"""ROS 2 bags (rosbag2, sqlite3 or MCAP storage) in and out, with rosbags (no ROS needed).

Import (:func:`read_bag`): the ``[ros]`` section of a map file names, per log channel, a topic,
its message type and a field (:class:`~loadtwin.io.channelmap.RosFieldMap`). Supported types:
``sensor_msgs/msg/Imu`` (``orientation.roll`` / ``orientation.pitch`` from the quaternion, ZYX
Tait-Bryan; REP-103 body axes x forward, y left, z up are ISO 8855's, so a positive pitch is
nose-down and a positive roll lifts the left side; ``angular_velocity.*``,
``linear_acceleration.*``), ``sensor_msgs/msg/JointState`` (``position`` of the named joint),
``sensor_msgs/msg/FluidPressure`` (``fluid_pressure``, Pa) and ``std_msgs/msg/Float64``
(``data``, in the unit the map declares). The standard types carry SI units (REP-103), so the
map must declare the field's own unit for them (``FluidPressure`` is Pa: a map saying bar is
refused). A message's time is its ``header.stamp`` (Float64 has none: the bag's receive time).
Messages are fused as CAN frames are (:mod:`loadtwin.io.fusion`): one sample per message of
``sample_on``; messages with the same time are all applied before the sample is made. A
channel's timeout is its map ``timeout`` or 2.5 median periods of its topic in the bag.

Export (:func:`write_bag`): a log as standard messages that Foxglove and the ROS 2 tools open
without loadtwin: ``/loadtwin/imu`` (Imu: orientation from roll and pitch with yaw 0, angular
velocity, linear acceleration; covariances 0 = unknown), ``/loadtwin/axle_roll`` (Float64
[rad]), ``/loadtwin/joint_states`` (JointState ``arm_angle``, ``implement_angle`` [rad]) and
``/loadtwin/pressure/<arm_cap|arm_rod|imp_cap|imp_rod>`` (FluidPressure [Pa]); the map
``reference-ros`` reads them back.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.errors import LogFormatError
from loadtwin.io.can import ImportStats, sample_stats, samples_frame
from loadtwin.io.channelmap import ChannelMap, MapFileError, RosFieldMap, normalize_unit
from loadtwin.io.fusion import FusedSample, Fuser, OutOfOrderError
from loadtwin.io.schema import SENSOR_NAMES

__all__ = ["BAG_STORAGES", "EXPORT_TOPICS", "read_bag", "write_bag"]

BAG_STORAGES = ("sqlite3", "mcap")
"""Storage plugins :func:`write_bag` writes."""

IMU = "sensor_msgs/msg/Imu"
JOINTS = "sensor_msgs/msg/JointState"
PRESSURE = "sensor_msgs/msg/FluidPressure"
FLOAT64 = "std_msgs/msg/Float64"

_FIELD_UNITS = {IMU: None, JOINTS: None, PRESSURE: "Pa"}
_IMU_UNITS = {
    "orientation": "rad",
    "angular_velocity": "rad/s",
    "linear_acceleration": "m/s^2",
}

EXPORT_TOPICS: dict[str, str] = {
    "/loadtwin/imu": IMU,
    "/loadtwin/axle_roll": FLOAT64,
    "/loadtwin/joint_states": JOINTS,
    "/loadtwin/pressure/arm_cap": PRESSURE,
    "/loadtwin/pressure/arm_rod": PRESSURE,
    "/loadtwin/pressure/imp_cap": PRESSURE,
    "/loadtwin/pressure/imp_rod": PRESSURE,
}
"""Topics :func:`write_bag` writes, with their message types."""

_PRESSURE_TOPICS = {
    "p_arm_cap": "/loadtwin/pressure/arm_cap",
    "p_arm_rod": "/loadtwin/pressure/arm_rod",
    "p_imp_cap": "/loadtwin/pressure/imp_cap",
    "p_imp_rod": "/loadtwin/pressure/imp_rod",
}


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _check_units(cm: ChannelMap) -> None:
    ros = cm.require_ros()
    for k, f in enumerate(ros.field):
        want: str | None
        if f.type == IMU:
            want = _IMU_UNITS.get(f.field.split(".")[0])
            if want is None:
                raise MapFileError(
                    f"field {f.field!r} is not an Imu field (orientation.roll, "
                    "orientation.pitch, angular_velocity.x/y/z, linear_acceleration.x/y/z)",
                    path=cm.path,
                    field=f"ros.field[{k}].field",
                    line=cm.line(f"ros.field[{k}].field"),
                )
        elif f.type == JOINTS:
            want = "rad" if f.field == "position" else "rad/s" if f.field == "velocity" else None
        elif f.type in _FIELD_UNITS:
            want = _FIELD_UNITS[f.type]
        elif f.type == FLOAT64:
            want = None
        else:
            raise MapFileError(
                f"message type {f.type!r} is not supported ({IMU}, {JOINTS}, {PRESSURE}, "
                f"{FLOAT64})",
                path=cm.path,
                field=f"ros.field[{k}].type",
                line=cm.line(f"ros.field[{k}].type"),
            )
        if want is not None and normalize_unit(f.unit) != want:
            raise MapFileError(
                f"{f.type} {f.field} is in {want} (REP-103) but the map says {f.unit!r}: a "
                "mismatch is refused",
                path=cm.path,
                field=f"ros.field[{k}].unit",
                line=cm.line(f"ros.field[{k}].unit"),
            )


def _quat_to_roll_pitch(q: Any) -> tuple[float, float]:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return roll, math.asin(s)


def _extract(msg: Any, f: RosFieldMap) -> float:
    if f.type == IMU and f.field.startswith("orientation."):
        roll, pitch = _quat_to_roll_pitch(msg.orientation)
        part = f.field.split(".", 1)[1]
        if part == "roll":
            return roll
        if part == "pitch":
            return pitch
        raise ValueError(f"Imu orientation has roll and pitch, not {part!r}")
    if f.type == JOINTS:
        names = list(msg.name)
        if f.joint not in names:
            return math.nan
        arr = getattr(msg, f.field)
        k = names.index(f.joint)
        return float(arr[k]) if k < len(arr) else math.nan
    obj = msg
    for part in f.field.split("."):
        obj = getattr(obj, part)
    return float(obj)


def _stamp(msg: Any, bag_ns: int) -> float:
    """The message's time [s]: its header stamp, else the bag's receive time (both whole
    nanoseconds, divided once, so equal stamps give equal times)."""
    h = getattr(msg, "header", None)
    ns = int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec) if h is not None else bag_ns
    return ns / 1e9


def read_bag(path: str | Path, channel_map: ChannelMap) -> tuple[pd.DataFrame, ImportStats]:
    """Read a rosbag2 (directory with ``metadata.yaml``; sqlite3 or MCAP storage) into a log
    table; see the module docstring.

    Raises:
        LogFormatError: Not a bag, a mapped topic absent from the bag (naming the topic and
            listing the bag's topics), a topic of another type, messages out of time order,
            no message of ``sample_on``.
        MapFileError: An unsupported type, a field or unit that does not fit it.
    """
    from rosbags.highlevel import AnyReader

    cm = channel_map
    ros = cm.require_ros()
    _check_units(cm)
    p = Path(path)
    if not p.exists():
        raise LogFormatError("no such bag", path=p)
    by_topic: dict[str, list[RosFieldMap]] = defaultdict(list)
    for f in ros.field:
        by_topic[f.topic].append(f)
    updates: list[tuple[float, str, dict[str, float]]] = []
    frames = 0
    try:
        with AnyReader([p], default_typestore=_typestore()) as reader:
            have = {c.topic: c.msgtype for c in reader.connections}
            for topic, fs in by_topic.items():
                if topic not in have:
                    raise LogFormatError(
                        f"topic {topic} (channel {fs[0].channel}) is not in the bag; it has: "
                        f"{', '.join(sorted(have)) or 'no topics'}",
                        path=p,
                        field=fs[0].channel,
                    )
                if have[topic] != fs[0].type:
                    raise LogFormatError(
                        f"topic {topic} is {have[topic]} in the bag, the map says {fs[0].type}",
                        path=p,
                        field=fs[0].channel,
                    )
            conns = [c for c in reader.connections if c.topic in by_topic]
            for conn, ts, raw in reader.messages(connections=conns):
                frames += 1
                msg = reader.deserialize(raw, conn.msgtype)
                vals = {f.channel: f.to_si(_extract(msg, f)) for f in by_topic[conn.topic]}
                updates.append((_stamp(msg, ts), conn.topic, vals))
    except LogFormatError:
        raise
    except Exception as e:  # rosbags' reader errors, a corrupt bag
        raise LogFormatError(f"cannot read the bag: {e}", path=p) from e
    timeouts = _timeouts(ros.field, updates)
    fuser = Fuser(ros.sample_on, timeouts, strict=True)
    samples: list[FusedSample] = []
    i = 0
    n = len(updates)
    while i < n:
        t = updates[i][0]
        j = i
        trig = False
        while j < n and updates[j][0] == t:
            _, topic, vals = updates[j]
            try:
                fuser.update(t, "", vals)
            except OutOfOrderError as e:
                raise LogFormatError(
                    f"message {j + 1} ({topic}, stamp {e.t:.9f} s) is earlier than a message "
                    f"before it ({e.newest:.9f} s): messages out of order",
                    path=p,
                    row=j,
                ) from None
            trig |= topic == ros.sample_on
            j += 1
        if trig:
            samples.append(fuser.sample(t))
        i = j
    if not samples:
        raise LogFormatError(f"no message on the sample_on topic {ros.sample_on}", path=p)
    return samples_frame(samples), sample_stats(frames, frames, samples)


def _timeouts(
    fields: Iterable[RosFieldMap], updates: list[tuple[float, str, dict[str, float]]]
) -> dict[str, float]:
    times: dict[str, list[float]] = defaultdict(list)
    for t, topic, _ in updates:
        times[topic].append(t)
    out: dict[str, float] = {}
    for f in fields:
        if f.timeout is not None:
            out[f.channel] = f.timeout
            continue
        ts = np.asarray(times.get(f.topic, []), dtype=float)
        d = np.diff(ts)
        d = d[d > 0]
        out[f.channel] = 2.5 * float(np.median(d)) if d.size else math.inf
    return out


def _time(t: float) -> tuple[int, int]:
    ns = round(t * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


def write_bag(df: pd.DataFrame, out: str | Path, storage: str = "sqlite3") -> int:
    """Write a log as a rosbag2 directory (``storage`` ``'sqlite3'`` or ``'mcap'``) with the
    topics of :data:`EXPORT_TOPICS`; returns the number of messages.

    Raises:
        ValueError: Unknown storage, or a negative time (ROS time starts at 0).
        FileExistsError: ``out`` exists (rosbags does not overwrite).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in BAG_STORAGES:
        raise ValueError(f"unknown storage {storage!r}; choose {', '.join(BAG_STORAGES)}")
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; rosbag2 writers do not overwrite")
    t = df["t"].to_numpy(dtype=float)
    if len(t) and t[0] < 0:
        raise ValueError(f"log time starts at {t[0]} s: a ROS time cannot be negative")
    ts = _typestore()
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Quat, Vec = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    Imu, Joints, Press, F64 = T[IMU], T[JOINTS], T[PRESSURE], T[FLOAT64]
    zero9 = np.zeros(9)
    cols = {n: df[n].to_numpy(dtype=float) for n in SENSOR_NAMES}
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    n = 0
    with Writer(out, version=8, storage_plugin=plugin) as w:
        conn = {
            topic: w.add_connection(topic, typ, typestore=ts)
            for topic, typ in EXPORT_TOPICS.items()
        }
        for i in range(len(t)):
            sec, nsec = _time(float(t[i]))
            stamp_ns = sec * 1_000_000_000 + nsec
            hdr = Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="chassis")
            r, p = cols["roll"][i], cols["pitch"][i]
            cr, sr, cp, sp = math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2)
            q = Quat(x=sr * cp, y=cr * sp, z=-sr * sp, w=cr * cp)  # ZYX with yaw 0
            imu = Imu(
                header=hdr,
                orientation=q,
                orientation_covariance=zero9,
                angular_velocity=Vec(x=cols["gyro_x"][i], y=cols["gyro_y"][i], z=cols["gyro_z"][i]),
                angular_velocity_covariance=zero9,
                linear_acceleration=Vec(x=cols["acc_x"][i], y=cols["acc_y"][i], z=cols["acc_z"][i]),
                linear_acceleration_covariance=zero9,
            )
            msgs: list[tuple[str, Any]] = [
                ("/loadtwin/imu", imu),
                ("/loadtwin/axle_roll", F64(data=float(cols["axle_roll"][i]))),
                (
                    "/loadtwin/joint_states",
                    Joints(
                        header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="loader"),
                        name=["arm_angle", "implement_angle"],
                        position=np.array([cols["arm_angle"][i], cols["implement_angle"][i]]),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                ),
            ]
            for ch, topic in _PRESSURE_TOPICS.items():
                msgs.append(
                    (
                        topic,
                        Press(
                            header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="loader"),
                            fluid_pressure=float(cols[ch][i]),
                            variance=0.0,
                        ),
                    )
                )
            for topic, m in msgs:
                w.write(conn[topic], stamp_ns, ts.serialize_cdr(m, EXPORT_TOPICS[topic]))
                n += 1
    return n

"""Bags as users have them: a simulated run written by rosbags' writers (and, for MCAP
with lz4 chunks, which rosbags cannot write, by the ``mcap`` library's writer) with the
layouts ``ros2 bag record -a`` / ``rosbag record -a`` produce.

* ``/imu``: the lab VN-100 driver's custom message (``vn_driver/msg/Vectornav``: header,
  nested ``sensor_msgs/Imu`` and ``sensor_msgs/MagneticField``, the raw ``$VNYMR``
  string). The string is formatted as a driver that re-prints the parsed numbers does
  (``%.3f``, no padding), so its length changes with the digits and the sign: the
  messages are not all of one size.
* ``/gps``: the lab GPS driver's ``gps_driver/msg/Customgps`` at 1 Hz with its raw
  ``$GPGGA`` string, interleaved with the IMU messages in log-time order.
* the ``-a`` extras: ``/rosout`` (log lines of varying length), ``/tf`` at 10 Hz (a
  sequence of ``TransformStamped``: variable-size structs), ``/tf_static`` once, and for
  ROS 2 ``/parameter_events`` once.

Formats (:data:`FORMATS`): ROS 2 MCAP uncompressed / zstd chunks (rosbags' storage
compression) / lz4 chunks, ROS 2 sqlite3, ROS 1 plain / bz2 / lz4 chunks.
Log time = header stamp + 2 ms (the recorder receives after the driver stamps).
"""

from __future__ import annotations

import functools
import operator
from pathlib import Path

import numpy as np

__all__ = ["FORMATS", "VN_MSG", "VN_TYPE", "GPS_TYPE", "drive_messages", "write_bag",
           "write_messages"]

FORMATS = ("mcap", "mcap-zstd", "mcap-lz4", "sqlite3", "ros1", "ros1-bz2", "ros1-lz4")
VN_MSG = ("std_msgs/Header header\nsensor_msgs/Imu imu\nsensor_msgs/MagneticField mag_field\n"
          "string vnymr_read\n")
VN_TYPE = "vn_driver/msg/Vectornav"
GPS_TYPE = "gps_driver/msg/Customgps"
_LOG_LAG_NS = 2_000_000


def typestore(ros1: bool):
    """rosbags' Noetic / Humble store with the two lab driver types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from imunav.io.writers import CUSTOMGPS_MSG

    s = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    s.register(get_types_from_msg(VN_MSG, VN_TYPE))
    s.register(get_types_from_msg(CUSTOMGPS_MSG, GPS_TYPE))
    if "tf2_msgs/msg/TFMessage" not in s.fielddefs:  # not in rosbags' Noetic store
        s.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n",
                                      "tf2_msgs/msg/TFMessage"))
    return s


def _checksummed(body: str) -> str:
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}"


def vnymr_unpadded(ypr_deg: np.ndarray, mag_gauss: np.ndarray, acc: np.ndarray,
                   gyro: np.ndarray) -> list[str]:
    """``$VNYMR`` sentences printed without padding (their length follows the digits)."""
    v = np.column_stack([ypr_deg, mag_gauss, acc, gyro])
    fmt = "VNYMR," + ",".join(["%.3f"] * 3 + ["%.4f"] * 3 + ["%.3f"] * 3 + ["%.6f"] * 3)
    return [_checksummed(fmt % tuple(row)) + "\r\n" for row in v.tolist()]


def drive_messages(rec, ros1: bool) -> list[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log time ns, serialised bytes) of every message, in log-time order.

    Serialised one by one with rosbags (``serialize_ros1`` / ``serialize_cdr``)."""
    from imunav.io.writers import gga_lines, ypr_to_quat_xyzw

    s = typestore(ros1)
    T = s.types
    ser = s.serialize_ros1 if ros1 else s.serialize_cdr
    Time, Header, V3 = (T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"],
                        T["geometry_msgs/msg/Vector3"])

    def header(ns: int, frame: str, seq: int = 0):
        st = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return Header(seq=seq, stamp=st, frame_id=frame) if ros1 else Header(stamp=st,
                                                                              frame_id=frame)

    imu, gps = rec.imu, rec.gps
    ns = np.round(imu.stamp_s * 1e9).astype(np.int64)
    ypr = imu.ypr
    q = ypr_to_quat_xyzw(ypr)
    lines = vnymr_unpadded(np.degrees(ypr), imu.mag_b * 1e4, imu.acc_b, imu.gyro_b)
    z9 = np.zeros(9)
    out: list[tuple[str, str, int, bytes]] = []
    zero = header(0, "")
    for i, (t, qq, g, a, m) in enumerate(zip(ns.tolist(), q.tolist(), imu.gyro_b.tolist(),
                                             imu.acc_b.tolist(), imu.mag_b.tolist(),
                                             strict=True)):
        im = T["sensor_msgs/msg/Imu"](
            header=zero, orientation=T["geometry_msgs/msg/Quaternion"](*qq),
            orientation_covariance=z9, angular_velocity=V3(*g), angular_velocity_covariance=z9,
            linear_acceleration=V3(*a), linear_acceleration_covariance=z9)
        mf = T["sensor_msgs/msg/MagneticField"](header=zero, magnetic_field=V3(*m),
                                                magnetic_field_covariance=z9)
        msg = T[VN_TYPE](header=header(t, "imu1_frame", i), imu=im, mag_field=mf,
                         vnymr_read=lines[i])
        out.append(("/imu", VN_TYPE, t + _LOG_LAG_NS, bytes(ser(msg, VN_TYPE))))
    gns = np.round(gps.stamp_s * 1e9).astype(np.int64).tolist()
    gga = gga_lines(gps)
    for i, t in enumerate(gns):
        msg = T[GPS_TYPE](header=header(t, "GPS1_Frame", i), latitude=float(gps.lat_deg[i]),
                          longitude=float(gps.lon_deg[i]), altitude=float(gps.alt_m[i]),
                          utm_easting=float(gps.utm_e_m[i]), utm_northing=float(gps.utm_n_m[i]),
                          zone=int(gps.utm_zone), letter=str(gps.utm_band),
                          hdop=float(gps.hdop[i]), gpgga_read=gga[i] + "\r\n")
        out.append(("/gps", GPS_TYPE, t + _LOG_LAG_NS, bytes(ser(msg, GPS_TYPE))))
    out += _extras(s, ros1, int(ns[0]), int(ns[-1]))
    out.sort(key=lambda x: x[2])
    return out


def _extras(s, ros1: bool, t0: int, t1: int) -> list[tuple[str, str, int, bytes]]:
    """``-a`` topics: /rosout, /tf, /tf_static (and /parameter_events in ROS 2)."""
    T = s.types
    ser = s.serialize_ros1 if ros1 else s.serialize_cdr
    Time = T["builtin_interfaces/msg/Time"]

    def stamp(ns: int):
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(ns: int, frame: str):
        return (T["std_msgs/msg/Header"](seq=0, stamp=stamp(ns), frame_id=frame) if ros1
                else T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame))

    def tf(ns: int, child: str, x: float):
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        return T["geometry_msgs/msg/TransformStamped"](header=header(ns, "odom"),
                                                       child_frame_id=child, transform=tr)

    out = []
    tft = "tf2_msgs/msg/TFMessage"
    logt = "rosgraph_msgs/msg/Log" if ros1 else "rcl_interfaces/msg/Log"
    out.append(("/tf_static", tft, t0, bytes(ser(T[tft](
        transforms=[tf(t0, "imu1_frame", 0.3), tf(t0, "GPS1_Frame", -0.5)]), tft))))
    for k, ns in enumerate(range(t0, t1, 100_000_000)):
        kids = [tf(ns, "base_link", k * 0.01)] + ([tf(ns, "map", 0.0)] if k % 7 == 0 else [])
        out.append(("/tf", tft, ns + 1_000_000, bytes(ser(T[tft](transforms=kids), tft))))
    for k, ns in enumerate(range(t0, t1, 10_000_000_000)):
        text = f"published {k * 400} IMU messages" + (" (buffer overrun)" if k % 5 == 4 else "")
        if ros1:
            msg = T[logt](header=header(ns, ""), level=2, name="/vectornav", msg=text,
                          file="driver.py", function="run", line=88 + k % 3, topics=["/imu"])
        else:
            msg = T[logt](stamp=stamp(ns), level=20, name="vectornav", msg=text,
                          file="driver.py", function="run", line=88 + k % 3)
        out.append(("/rosout", logt, ns + 3_000_000, bytes(ser(msg, logt))))
    if not ros1:
        pt = "rcl_interfaces/msg/ParameterEvent"
        out.append(("/parameter_events", pt, t0, bytes(ser(T[pt](
            stamp=stamp(t0), node="/vectornav", new_parameters=[], changed_parameters=[],
            deleted_parameters=[]), pt))))
    return out


def write_messages(folder: Path, fmt: str, msgs: list[tuple[str, str, int, bytes]],
                   name: str = "drive") -> Path:
    """Write ``msgs`` (from :func:`drive_messages` of the matching ROS version) in ``fmt``
    under ``folder``; returns the path to give a reader (bag file or bag directory)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; choose from {FORMATS}")
    ros1 = fmt.startswith("ros1")
    s = typestore(ros1)
    if ros1:
        from rosbags.rosbag1 import Writer as W1

        path = folder / f"{name}{fmt[4:]}.bag"
        w1 = W1(path)
        if fmt != "ros1":
            w1.set_compression(getattr(W1.CompressionFormat, fmt.split("-")[1].upper()))
        with w1:
            _write_all(msgs, lambda t, mt: w1.add_connection(t, mt, typestore=s), w1.write)
        return path
    if fmt == "mcap-lz4":
        return _write_mcap_lz4(folder / f"{name}_lz4.mcap", msgs, s)
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    path = folder / f"{name}_{fmt}"
    plugin = StoragePlugin.SQLITE3 if fmt == "sqlite3" else StoragePlugin.MCAP
    w2 = Writer(path, version=9, storage_plugin=plugin)
    if fmt == "mcap-zstd":
        w2.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w2:
        _write_all(msgs, lambda t, mt: w2.add_connection(t, mt, typestore=s), w2.write)
    return path


def _write_all(msgs, add, write) -> None:
    conns: dict[str, object] = {}
    for topic, msgtype, ns, data in msgs:
        c = conns.get(topic)
        if c is None:
            c = conns[topic] = add(topic, msgtype)
        write(c, ns, data)


def _write_mcap_lz4(path: Path, msgs, s) -> Path:
    """A bare .mcap with lz4 chunks and ros2msg schemas, by the ``mcap`` library."""
    from mcap.writer import CompressionType, Writer

    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.LZ4)
        w.start(profile="ros2", library="imunav benchmark (mcap writer)")
        chans: dict[str, int] = {}
        for topic, msgtype, ns, data in msgs:
            cid = chans.get(topic)
            if cid is None:
                text, _ = s.generate_msgdef(msgtype, ros_version=2)
                sid = w.register_schema(msgtype, "ros2msg", text.encode())
                cid = chans[topic] = w.register_channel(topic, "cdr", sid)
            w.add_message(cid, log_time=ns, data=data, publish_time=ns)
        w.finish()
    return path


def write_bag(folder: Path, fmt: str, rec, name: str = "drive") -> Path:
    """:func:`drive_messages` of ``rec`` written in ``fmt`` (see :func:`write_messages`)."""
    return write_messages(folder, fmt, drive_messages(rec, fmt.startswith("ros1")), name)

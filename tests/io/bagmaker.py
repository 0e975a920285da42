"""Build small bags of every format in tmp_path with rosbags (known truth, seeded RNG)."""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

VN_MSG = (
    "std_msgs/Header header\nsensor_msgs/Imu imu\nsensor_msgs/MagneticField mag_field\n"
    "string vnymr_read\n"
)
GPS_MSG = (
    "std_msgs/Header header\nfloat64 latitude\nfloat64 longitude\nfloat64 altitude\n"
    "float64 utm_easting\nfloat64 utm_northing\nuint8 zone\nstring letter\nfloat64 hdop\n"
    "string gpgga_read\n"
)
VN_TYPE = "vn_driver/msg/Vectornav"
GPS_TYPE = "gps_driver/msg/Customgps"
T0_NS = 1_711_303_183_000_000_000


def exact_s(ns) -> np.ndarray:
    """Float seconds of int nanoseconds, correctly rounded (exact rational arithmetic): the
    oracle for the importer's stamps (``ns / 1e9`` rounds twice, up to 0.24 us off)."""
    from fractions import Fraction

    return np.array([float(Fraction(int(v), 10**9)) for v in np.ravel(ns)])


def store(ros1: bool):
    s = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    s.register(get_types_from_msg(VN_MSG, VN_TYPE))
    s.register(get_types_from_msg(GPS_MSG, GPS_TYPE))
    return s


@dataclass
class ImuTruth:
    stamp_ns: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    mag_t: np.ndarray
    ypr: np.ndarray


def imu_truth(n: int, rate: float = 40.0, seed: int = 1, t0_ns: int = T0_NS) -> ImuTruth:
    rng = np.random.default_rng(seed)
    stamp = t0_ns + np.round(np.arange(n) * 1e9 / rate).astype(np.int64) + rng.integers(0, 1000, n)
    yaw = np.radians(np.linspace(-170, 170, n))
    ypr = np.column_stack([yaw, np.radians(rng.uniform(-5, 5, n)), np.radians(rng.uniform(-5, 5, n))])
    # values on the VN-100's wire grid so that a $VNYMR line carries them exactly
    acc = np.round(rng.normal([0, 0, -9.8], 0.3, (n, 3)), 3)
    gyro = np.round(rng.normal(0, 0.05, (n, 3)), 6)
    mag_g = np.round(rng.normal([0.2, 0.0, -0.45], 0.05, (n, 3)), 4)
    return ImuTruth(stamp, acc, gyro, mag_g * 1e-4, np.round(np.degrees(ypr), 3) * np.pi / 180)


def _quat(ypr: np.ndarray) -> np.ndarray:
    y, p, r = ypr / 2.0
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def header(s, ros1: bool, ns: int, frame: str = "imu1_frame", seq: int = 0):
    T = s.types
    t = T["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
    if ros1:
        return T["std_msgs/msg/Header"](seq=seq, stamp=t, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=t, frame_id=frame)


def vn_msgs(s, ros1: bool, truth: ImuTruth, *, mag_scale: float = 1e4, header_ns=None,
            raw: bool = True, zero_fields: bool = False, nested_zero: bool = True):
    """Vectornav messages: mag in gauss (scale 1e4 from tesla) or tesla (scale 1)."""
    from imunav.protocol import vn100

    T = s.types
    lines = vn100.format_vnymr_block(truth.ypr, truth.mag_t, truth.acc, truth.gyro) if raw else None
    out = []
    z9 = np.zeros(9)
    for i in range(truth.stamp_ns.shape[0]):
        hns = int(truth.stamp_ns[i] if header_ns is None else header_ns[i])
        inner = header(s, ros1, 0 if nested_zero else hns, "" if nested_zero else "imu1_frame")
        q = _quat(truth.ypr[i])
        V3 = T["geometry_msgs/msg/Vector3"]
        if zero_fields:
            gy, ac, mg, qq = V3(x=0.0, y=0.0, z=0.0), V3(x=0.0, y=0.0, z=0.0), V3(x=0.0, y=0.0, z=0.0), T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0)
        else:
            gy = V3(x=truth.gyro[i, 0], y=truth.gyro[i, 1], z=truth.gyro[i, 2])
            ac = V3(x=truth.acc[i, 0], y=truth.acc[i, 1], z=truth.acc[i, 2])
            m = truth.mag_t[i] * mag_scale
            mg = V3(x=m[0], y=m[1], z=m[2])
            qq = T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
        imu = T["sensor_msgs/msg/Imu"](header=inner, orientation=qq, orientation_covariance=z9,
                                       angular_velocity=gy, angular_velocity_covariance=z9,
                                       linear_acceleration=ac, linear_acceleration_covariance=z9)
        mf = T["sensor_msgs/msg/MagneticField"](header=inner, magnetic_field=mg,
                                                magnetic_field_covariance=z9)
        line = (lines[i] + "\r\n") if raw else ""
        out.append(T[VN_TYPE](header=header(s, ros1, hns, seq=i), imu=imu, mag_field=mf,
                              vnymr_read=line))
    return out


def gga_line(utc_s: float, lat: float, lon: float, alt: float = 10.5, q: int = 1, hdop: float = 1.2) -> str:
    from imunav.protocol._sentence import xor8

    hh, mm, ss = int(utc_s // 3600), int(utc_s % 3600 // 60), utc_s % 60
    la, lo = abs(lat), abs(lon)
    body = (f"GPGGA,{hh:02d}{mm:02d}{ss:06.3f},{int(la):02d}{(la % 1) * 60:07.4f},"
            f"{'N' if lat >= 0 else 'S'},{int(lo):03d}{(lo % 1) * 60:07.4f},{'E' if lon >= 0 else 'W'},"
            f"{q},08,{hdop:.1f},{alt:.1f},M,-33.8,M,,0000")
    return f"${body}*{xor8(body):02X}"


def gps_truth(m: int, seed: int = 2, t0_ns: int = T0_NS):
    rng = np.random.default_rng(seed)
    stamp = t0_ns + np.arange(m, dtype=np.int64) * 1_000_000_000 + 233_000_000
    lat = 42.3371 + np.cumsum(rng.normal(0, 1e-5, m))
    lon = -71.0895 + np.cumsum(rng.normal(0, 1e-5, m))
    alt = np.round(rng.uniform(5, 15, m), 1)
    return stamp, lat, lon, alt


def gps_msgs(s, ros1: bool, stamp, lat, lon, alt, *, flip_lon_sign: bool = False, utm=None):
    from imunav.geo import latlon_to_utm

    T = s.types
    e, n, zone, band = latlon_to_utm(lat, lon) if utm is None else utm
    out = []
    for i in range(stamp.shape[0]):
        utc = (int(stamp[i]) // 1_000_000_000) % 86400
        line = gga_line(float(utc), lat[i], lon[i], alt[i])
        lo = abs(lon[i]) if flip_lon_sign else lon[i]
        out.append(T[GPS_TYPE](header=header(s, ros1, int(stamp[i]), "GPS1_Frame", i), latitude=lat[i],
                               longitude=lo, altitude=alt[i], utm_easting=e[i], utm_northing=n[i],
                               zone=zone, letter=band, hdop=1.2, gpgga_read=line))
    return out


def write(path: Path, fmt: str, topics: list[tuple[str, str, object, list, list[int]]],
          strip_defs: bool = False) -> Path:
    """Write a bag: fmt 'ros1' | 'sqlite3' | 'mcap'; topics: (topic, msgtype, store, msgs, ts)."""
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        p = path.with_suffix(".bag")
        with Writer(p) as w:
            for topic, msgtype, st, msgs, ts in topics:
                c = w.add_connection(topic, msgtype, typestore=st)
                for m, t in zip(msgs, ts, strict=True):
                    w.write(c, int(t), st.serialize_ros1(m, msgtype))
        return p
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for topic, msgtype, st, msgs, ts in topics:
            c = w.add_connection(topic, msgtype, typestore=st)
            for m, t in zip(msgs, ts, strict=True):
                w.write(c, int(t), st.serialize_cdr(m, msgtype))
    if strip_defs:
        db = next(path.glob("*.db3"))
        con = sqlite3.connect(db)
        con.execute("DELETE FROM message_definitions")
        con.commit()
        con.close()
    return path


def recorder_bag(path: Path, seconds: int = 30, rate: float = 40.0, fmt: str = "mcap",
                 orientation: bool = True, raw: bool = True) -> Path:
    """A bag with the topics ``imunav record`` writes (ROS 2 standard messages, 'fmt'
    'mcap' or 'sqlite3'): /imu sensor_msgs/Imu, /imu/mag MagneticField, /imu/raw String
    (every $VNYMR line), /gps/fix NavSatFix, /gps/vel TwistStamped, /gps/raw String (a GGA
    and an RMC per second, 50 us apart). ``seconds`` fixes at 1 Hz, IMU at ``rate``;
    ``orientation=False``: an all-zero quaternion (a driver that does not fill it);
    ``raw=False``: without the raw string topics."""
    import datetime as dt

    from imunav.protocol import nmea, vn100

    s = get_typestore(Stores.ROS2_HUMBLE)
    T = s.types
    tr = imu_truth(int(seconds * rate), rate)
    stamp, lat, lon, alt = gps_truth(seconds)

    def hdr(ns: int, frame: str):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id=frame)

    V, Q, z9 = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], np.zeros(9)
    q = _quat(tr.ypr.T).T if orientation else np.zeros((tr.ypr.shape[0], 4))
    imu, mag, imu_raw = [], [], []
    lines = vn100.format_vnymr_block(tr.ypr, tr.mag_t, tr.acc, tr.gyro)
    for i in range(tr.stamp_ns.shape[0]):
        h = hdr(int(tr.stamp_ns[i]), "imu_frd")
        imu.append(T["sensor_msgs/msg/Imu"](
            header=h, orientation=Q(x=q[i, 0], y=q[i, 1], z=q[i, 2], w=q[i, 3]),
            orientation_covariance=z9, angular_velocity=V(*tr.gyro[i]),
            angular_velocity_covariance=z9, linear_acceleration=V(*tr.acc[i]),
            linear_acceleration_covariance=z9))
        mag.append(T["sensor_msgs/msg/MagneticField"](
            header=h, magnetic_field=V(*tr.mag_t[i]), magnetic_field_covariance=z9))
        imu_raw.append(T["std_msgs/msg/String"](data=lines[i] + "\r\n"))
    fix, vel, gps_raw, raw_ts = [], [], [], []
    day = dt.date(2024, 3, 24)
    for i in range(seconds):
        ns = int(stamp[i])
        utc = float((ns // 10**9) % 86400)
        fix.append(T["sensor_msgs/msg/NavSatFix"](
            header=hdr(ns, "gps"), status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=lat[i], longitude=lon[i], altitude=alt[i], position_covariance=z9,
            position_covariance_type=0))
        vel.append(T["geometry_msgs/msg/TwistStamped"](
            header=hdr(ns + 50_000, "gps"),
            twist=T["geometry_msgs/msg/Twist"](linear=V(x=2.0, y=0.0, z=0.0),
                                              angular=V(x=0.0, y=0.0, z=0.0))))
        gps_raw.append(T["std_msgs/msg/String"](
            data=nmea.format_gga(utc, lat[i], lon[i], alt_m=alt[i], hdop=1.2) + "\r\n"))
        gps_raw.append(T["std_msgs/msg/String"](
            data=nmea.format_rmc(utc, lat[i], lon[i], speed_mps=2.0,
                                 course_rad=np.pi / 2, date=day) + "\r\n"))
        raw_ts += [ns, ns + 50_000]
    ts = [int(t) for t in tr.stamp_ns]
    topics = [
        ("/imu", "sensor_msgs/msg/Imu", s, imu, ts),
        ("/imu/mag", "sensor_msgs/msg/MagneticField", s, mag, ts),
        ("/imu/raw", "std_msgs/msg/String", s, imu_raw, ts),
        ("/gps/fix", "sensor_msgs/msg/NavSatFix", s, fix, [int(t) for t in stamp]),
        ("/gps/vel", "geometry_msgs/msg/TwistStamped", s, vel, [int(t) + 50_000 for t in stamp]),
        ("/gps/raw", "std_msgs/msg/String", s, gps_raw, raw_ts),
    ]
    write(path, fmt, [t for t in topics if raw or not t[0].endswith("/raw")])
    return path


def record_a_topics(s, ros1: bool, stamp_ns: np.ndarray, seed: int = 7) -> list:
    """What ``rosbag record -a`` (ROS 1) / ``ros2 bag record -a`` (ROS 2) records next to
    the sensors, as (topic, msgtype, store, msgs, receive ns) over the span of ``stamp_ns``:
    /rosout and /rosout_agg (rosgraph_msgs/Log with a ``string[] topics`` of varying length;
    rcl_interfaces/msg/Log in ROS 2), /tf at 10 Hz (tf2_msgs/TFMessage, one or two
    transforms), /tf_static once, /diagnostics at 1 Hz (diagnostic_msgs/DiagnosticArray with
    key/value strings) and, in ROS 2, /parameter_events (rcl_interfaces/msg/ParameterEvent).
    A log line may quote a raw sentence (a driver logging what it read): never a stream."""
    rng = np.random.default_rng(seed)
    if ros1 and "tf2_msgs/msg/TFMessage" not in s.fielddefs:
        s.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                      "tf2_msgs/msg/TFMessage"))
    T = s.types
    t0, t1 = int(stamp_ns[0]), int(stamp_ns[-1])
    Time = T["builtin_interfaces/msg/Time"]

    def tm(ns: int):
        return Time(sec=ns // 10**9, nanosec=ns % 10**9)

    # logs every ~0.7 s, some quoting sentences the drivers read
    log_ns = np.arange(t0, t1, 700_000_000, dtype=np.int64) + 1_000
    logs = []
    for i, ns in enumerate(log_ns.tolist()):
        text = ["node started", "reading $VNYMR,+010.000,-001.000,+000.500,0.2,0.0,-0.4,0.0,0.0,"
                "-9.8,0.0,0.0,0.0*5E", "got $GPGGA,120000.000,4220.2260,N,07105.3700,W,1,08,1.2,"
                "10.5,M,-33.8,M,,0000*4A", "latency high"][i % 4]
        if ros1:
            logs.append(T["rosgraph_msgs/msg/Log"](
                header=header(s, True, ns, "", i), level=[1, 2, 4, 8][i % 4], name=f"/node_{i % 3}",
                msg=text, file="driver.py", function="loop", line=10 + i,
                topics=[f"/t{j}" for j in range(i % 4)]))
        else:
            logs.append(T["rcl_interfaces/msg/Log"](
                stamp=tm(ns), level=[10, 20, 30, 40][i % 4], name=f"node_{i % 3}", msg=text,
                file="driver.py", function="loop", line=10 + i))
    log_type = "rosgraph_msgs/msg/Log" if ros1 else "rcl_interfaces/msg/Log"
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]

    def tfs(ns: int, k: int):
        return T["tf2_msgs/msg/TFMessage"](transforms=[
            T["geometry_msgs/msg/TransformStamped"](
                header=header(s, ros1, ns, "odom" if j == 0 else "base_link"),
                child_frame_id="base_link" if j == 0 else f"sensor_{j}",
                transform=T["geometry_msgs/msg/Transform"](
                    translation=V3(x=float(rng.normal()), y=float(rng.normal()), z=0.0),
                    rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0)))
            for j in range(k)])

    tf_ns = np.arange(t0, t1, 100_000_000, dtype=np.int64) + 2_000
    tf = [tfs(ns, 1 + i % 2) for i, ns in enumerate(tf_ns.tolist())]
    D, KV = T["diagnostic_msgs/msg/DiagnosticStatus"], T["diagnostic_msgs/msg/KeyValue"]
    dg_ns = np.arange(t0, t1, 1_000_000_000, dtype=np.int64) + 3_000
    diag = [T["diagnostic_msgs/msg/DiagnosticArray"](
        header=header(s, ros1, ns, ""), status=[
            D(level=b"\x00"[0] if not ros1 else 0, name=f"imu: rate{'!' * (i % 3)}",
              message="ok", hardware_id="vn100",
              values=[KV(key=f"k{j}", value=str(j * i)) for j in range(i % 3)])
            for _ in range(1 + i % 2)])
        for i, ns in enumerate(dg_ns.tolist())]
    out = [
        ("/rosout", log_type, s, logs, log_ns.tolist()),
        ("/rosout_agg" if ros1 else "/rosout_agg", log_type, s, logs, (log_ns + 500).tolist()),
        ("/tf", "tf2_msgs/msg/TFMessage", s, tf, tf_ns.tolist()),
        ("/tf_static", "tf2_msgs/msg/TFMessage", s, [tfs(t0, 2)], [t0 + 10]),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", s, diag, dg_ns.tolist()),
    ]
    if not ros1:
        P, PV = T["rcl_interfaces/msg/Parameter"], T["rcl_interfaces/msg/ParameterValue"]
        ev_ns = [t0 + 5_000, t0 + 6_000, (t0 + t1) // 2]
        events = [T["rcl_interfaces/msg/ParameterEvent"](
            stamp=tm(ns), node=f"/driver_{i}",
            new_parameters=[P(name=f"p{j}", value=PV(
                type=4, bool_value=False, integer_value=0, double_value=0.0,
                string_value=f"v{j}" * (j + 1), byte_array_value=np.zeros(0, np.uint8),
                bool_array_value=np.zeros(0, bool), integer_array_value=np.zeros(0, np.int64),
                double_array_value=np.zeros(j, np.float64), string_array_value=["a"] * j))
                for j in range(i + 1)],
            changed_parameters=[], deleted_parameters=[])
            for i, ns in enumerate(ev_ns)]
        out.append(("/parameter_events", "rcl_interfaces/msg/ParameterEvent", s, events, ev_ns))
    return out

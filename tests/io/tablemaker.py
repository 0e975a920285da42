"""Tables as the field's tools write them (known truth): MATLAB ``writetable`` of
``rosbag``-read messages, ``rostopic echo -p``, bagpy's CSVs, pandas ``to_csv`` of a frame
of rosbags-read messages. Written with Python's csv module in each tool's layout (column
names, quoting, date-time text) in tmp_path."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path
from zoneinfo import ZoneInfo

import bagmaker as bm
import numpy as np

NY = ZoneInfo("America/New_York")


def matlab_time(ns: np.ndarray, tz=NY) -> list[str]:
    """MATLAB datetime text in the local zone, format 'yyyy/MM/dd/HH:mm:ss.SSSSSS'."""
    out = []
    for v in np.asarray(ns).tolist():
        t = dt.datetime.fromtimestamp(v // 10**9, tz=dt.UTC).replace(microsecond=(v % 10**9) // 1000)
        out.append(t.astimezone(tz).strftime("%Y/%m/%d/%H:%M:%S.%f"))
    return out


def _write(path: Path, header: list[str], rows: list[list]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f, quoting=csv.QUOTE_MINIMAL, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
    return path


def matlab_imu(path: Path, truth: bm.ImuTruth, recv_ns: np.ndarray, tz=NY) -> Path:
    """IMU messages (vn_driver/Vectornav) read in MATLAB and written with writetable."""
    from imunav.protocol import vn100

    lines = vn100.format_vnymr_block(truth.ypr, truth.mag_t, truth.acc, truth.gyro)
    q = bm._quat(truth.ypr.T).T
    header = (["time", "Headerseq", "Headerstampsecs", "Headerstampnsecs", "Headerframe_id",
               "IMUHeaderseq", "IMUHeaderstampsecs", "IMUHeaderstampnsecs", "IMUHeaderframe_id"]
              + [f"IMUorientation{a}" for a in "xyzw"]
              + [f"IMUorientation_covariance_{k}" for k in range(1, 10)]
              + [f"IMUangular_velocity{a}" for a in "xyz"]
              + [f"IMUangular_velocity_covariance_{k}" for k in range(1, 10)]
              + [f"IMUlinear_acceleration{a}" for a in "xyz"]
              + [f"IMUlinear_acceleration_covariance_{k}" for k in range(1, 10)]
              + ["MagFieldHeaderseq", "MagFieldHeaderstampsecs", "MagFieldHeaderstampnsecs",
                 "MagFieldHeaderframe_id"]
              + [f"MagFieldmagnetic_field{a}" for a in "xyz"]
              + [f"MagFieldmagnetic_field_covariance_{k}" for k in range(1, 10)]
              + ["VNYMR"])
    times = matlab_time(recv_ns, tz)
    rows = []
    for i in range(truth.stamp_ns.shape[0]):
        ns = int(truth.stamp_ns[i])
        rows.append([times[i], i, ns // 10**9, ns % 10**9, "imu1_frame", 0, 0, 0, ""]
                    + [repr(float(x)) for x in q[i]] + [0] * 9
                    + [repr(float(x)) for x in truth.gyro[i]] + [0] * 9
                    + [repr(float(x)) for x in truth.acc[i]] + [0] * 9
                    + [0, 0, 0, ""] + [repr(float(x)) for x in truth.mag_t[i] * 1e4] + [0] * 9
                    + [lines[i] + "\r\n"])
    return _write(path, header, rows)


def matlab_gps(path: Path, stamp_ns: np.ndarray, lat, lon, alt, recv_ns: np.ndarray, tz=NY,
               *, utm=None, gga: bool = False, zero_header: bool = False) -> Path:
    """GPS messages (gps_driver/Customgps) from MATLAB: the header stamp is the fix's UTC
    seconds of day (the driver put the GGA time there; 0 with ``zero_header``), ``time``
    the local receive time; ``gga``: the raw GPGGA sentence in a last column."""
    from imunav.geo import latlon_to_utm

    e, n, zone, band = latlon_to_utm(np.asarray(lat), np.asarray(lon)) if utm is None else utm
    header = ["time", "Headerseq", "Headerstampsecs", "Headerstampnsecs", "Headerframe_id",
              "Latitude", "Longitude", "Altitude", "UTM_easting", "UTM_northing", "Zone", "Letter"]
    if gga:
        header.append("GPGGA")
    times = matlab_time(recv_ns, tz)
    rows = []
    for i in range(stamp_ns.shape[0]):
        ns = int(stamp_ns[i])
        sod = (ns // 10**9) % 86400
        row = [times[i], i, 0 if zero_header else sod, 0 if zero_header else ns % 10**9, "GPS1_Frame", repr(float(lat[i])), repr(float(lon[i])),
               repr(float(alt[i])), repr(float(e[i])), repr(float(n[i])), zone, band]
        if gga:
            row.append(bm.gga_line(float(sod), float(lat[i]), float(lon[i]), float(alt[i])))
        rows.append(row)
    return _write(path, header, rows)


def rostopic_echo_imu(path: Path, truth: bm.ImuTruth, recv_ns: np.ndarray) -> Path:
    """``rostopic echo -p /imu > imu.csv`` of sensor_msgs/Imu: '%time' receive ns,
    'field.header.stamp' ns, 'field.*' paths, covariance arrays as field.x0..x8."""
    q = bm._quat(truth.ypr.T).T
    header = (["%time", "field.header.seq", "field.header.stamp", "field.header.frame_id"]
              + [f"field.orientation.{a}" for a in "xyzw"]
              + [f"field.orientation_covariance{k}" for k in range(9)]
              + [f"field.angular_velocity.{a}" for a in "xyz"]
              + [f"field.angular_velocity_covariance{k}" for k in range(9)]
              + [f"field.linear_acceleration.{a}" for a in "xyz"]
              + [f"field.linear_acceleration_covariance{k}" for k in range(9)])
    rows = [[int(recv_ns[i]), i, int(truth.stamp_ns[i]), "imu"]
            + [repr(float(x)) for x in q[i]] + [0.0] * 9
            + [repr(float(x)) for x in truth.gyro[i]] + [0.0] * 9
            + [repr(float(x)) for x in truth.acc[i]] + [0.0] * 9
            for i in range(truth.stamp_ns.shape[0])]
    return _write(path, header, rows)


def bagpy_gps(path: Path, stamp_ns: np.ndarray, lat, lon, alt, recv_ns: np.ndarray) -> Path:
    """bagpy's ``b.message_by_topic('/fix')`` CSV of sensor_msgs/NavSatFix: 'Time' float
    receive seconds, 'header.stamp.secs' / 'header.stamp.nsecs', dotted field paths."""
    header = ["Time", "header.seq", "header.stamp.secs", "header.stamp.nsecs", "header.frame_id",
              "status.status", "status.service", "latitude", "longitude", "altitude",
              "position_covariance", "position_covariance_type"]
    rows = [[repr(int(recv_ns[i]) / 1e9), i, int(stamp_ns[i]) // 10**9, int(stamp_ns[i]) % 10**9,
             "gps", 0, 1, repr(float(lat[i])), repr(float(lon[i])), repr(float(alt[i])),
             "(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)", 0]
            for i in range(stamp_ns.shape[0])]
    return _write(path, header, rows)


def pandas_imu(path: Path, truth: bm.ImuTruth, recv_ns: np.ndarray) -> Path:
    """``df.to_csv()`` of a frame of rosbags-read sensor_msgs/Imu messages indexed by the
    log time as a pandas DatetimeIndex (UTC, nanoseconds): an unnamed first column of
    ISO text with '+00:00', then the chosen dotted keys."""
    header = ["", "header.stamp.sec", "header.stamp.nanosec"] \
        + [f"angular_velocity.{a}" for a in "xyz"] + [f"linear_acceleration.{a}" for a in "xyz"]
    rows = []
    for i in range(truth.stamp_ns.shape[0]):
        v = int(recv_ns[i])
        t = dt.datetime.fromtimestamp(v // 10**9, tz=dt.UTC)
        idx = t.strftime("%Y-%m-%d %H:%M:%S") + f".{v % 10**9:09d}+00:00"
        ns = int(truth.stamp_ns[i])
        rows.append([idx, ns // 10**9, ns % 10**9] + [repr(float(x)) for x in truth.gyro[i]]
                    + [repr(float(x)) for x in truth.acc[i]])
    return _write(path, header, rows)

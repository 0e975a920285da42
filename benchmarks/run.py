"""The whole benchmark table: imunav against the libraries users pick instead, same data.

    .venv/bin/python benchmarks/run.py                 # N = 1,000,000 samples
    .venv/bin/python benchmarks/run.py --quick         # N = 100,000
    .venv/bin/python benchmarks/run.py --n 300000 --only ahrs,allan

Data is generated on the fly (a drive-like IMU stream, $VNYMR and $GPGGA lines, a ROS 2
MCAP bag of custom VN-100 messages). Each task is run by imunav and by the reference
libraries on the same data, in one process: ahrs (Madgwick, Mahony, Complementary; pure
Python), imufusion (C, called per sample from Python), filterpy (a yaw + gyro-bias Kalman
filter, the textbook alternative to the complementary heading filter), rosbags
(per-message deserialisation), pynmea2 (per-line parsing), allantools (overlapping Allan
deviation).
Slow references run on a subset and are extrapolated linearly (the table says so). The
floor is one pass over the same arrays in memory. Memory: tracemalloc peak of one imunav
AHRS run against the input size, and the process peak RSS.

Benchmark dependencies are the optional ``bench`` extra (``pip install -e .[bench]``); a
missing one only drops its rows. Nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import Row, Seconds, best_of, format_table, make_imu_arrays, timed  # noqa: E402

__all__ = ["run_all", "main", "SECTIONS"]

FS = 40.0
SECTIONS = ("floor", "ahrs", "heading", "import", "parse", "allan", "analyze", "commands",
            "coldstart", "fusion", "memory")


def _have(mod: str) -> bool:
    return importlib.util.find_spec(mod) is not None


def _version(mod: str) -> str:
    try:
        from importlib.metadata import version

        return version({"ahrs": "AHRS", "allantools": "AllanTools"}.get(mod, mod))
    except Exception:  # noqa: BLE001 - only for a label
        return "?"


def _timed(fn: Callable[[], object]) -> Seconds:
    return timed(fn)


def _cpu(sec: float) -> float:
    return getattr(sec, "cpu", float("nan"))


def _rows_for(
    task: str,
    n: int,
    ours: tuple[str, float, int, str],
    refs: Iterable[tuple[str, float, int, str]],
) -> list[Row]:
    """imunav's row then the references' rows with the ratio of CPU times (of wall times
    when a CPU time is unknown): how many times faster imunav is."""
    name, sec, m, note = ours
    ours_s, ours_c = sec * n / m, _cpu(sec) * n / m
    rows = [Row(task, name, n, ours_s, m, note=note, cpu_seconds=ours_c)]
    for rname, rsec, rm, rnote in refs:
        s, c = rsec * n / rm, _cpu(rsec) * n / rm
        ratio = c / ours_c if np.isfinite(c) and np.isfinite(ours_c) and ours_c > 0 else s / ours_s
        rows.append(Row(task, rname, n, s, rm, ratio=ratio, note=rnote, cpu_seconds=c))
    return rows


# ----------------------------------------------------------------------------- floor


def bench_floor(data: dict[str, np.ndarray], repeat: int) -> list[Row]:
    """One pass over the (N,) stamps and three (N, 3) arrays: numpy sum and a numba loop."""
    from numba import njit

    @njit(cache=False, fastmath=True)
    def one_pass(t, a, g, m):  # pragma: no cover - compiled
        s = 0.0
        for k in range(t.shape[0]):
            s += t[k] + a[k, 0] + a[k, 1] + a[k, 2] + g[k, 0] + g[k, 1] + g[k, 2]
            s += m[k, 0] + m[k, 1] + m[k, 2]
        return s

    t, a, g, m = data["stamp_s"], data["acc_b"], data["gyro_b"], data["mag_b"]
    n = t.shape[0]
    one_pass(t[:10], a[:10], g[:10], m[:10])
    s_np = best_of(lambda: (t.sum(), a.sum(), g.sum(), m.sum()), repeat)
    s_nb = best_of(lambda: one_pass(t, a, g, m), repeat)
    mb = (t.nbytes + a.nbytes + g.nbytes + m.nbytes) / 1e6
    return [
        Row(
            "floor: one pass over the data",
            "np.sum of stamp, acc, gyro, mag",
            n,
            s_np,
            n,
            note=f"{mb:.0f} MB read",
            cpu_seconds=s_np.cpu,
        ),
        Row(
            "floor: one pass over the data",
            "numba loop reading every sample",
            n,
            s_nb,
            n,
            note="serial, like a filter",
            cpu_seconds=s_nb.cpu,
        ),
    ]


# ----------------------------------------------------------------------------- AHRS


def _ahrs_lib_subset(n: int, quick: bool) -> int:
    return min(n, 3_000 if quick else 20_000)


def _fusion_loop(gyr_dps, acc_g, mag, use_mag: bool):
    import imufusion

    f = imufusion.Ahrs()
    f.set_settings(
        imufusion.AhrsSettings(
            sample_rate=FS,
            convention=imufusion.CONVENTION_NED,
            gain=0.5,
            gyroscope_range=0.0,
            acceleration_rejection=0.0,
            magnetic_rejection=0.0,
            rejection_timeout=0,
        )
    )
    q = np.empty((gyr_dps.shape[0], 4))
    if use_mag:
        for k in range(gyr_dps.shape[0]):
            f.update(gyr_dps[k], acc_g[k], mag[k])
            q[k] = f.get_quaternion()
    else:
        for k in range(gyr_dps.shape[0]):
            f.update_no_magnetometer(gyr_dps[k], acc_g[k])
            q[k] = f.get_quaternion()
    return q


def bench_ahrs(data: dict[str, np.ndarray], quick: bool, repeat: int) -> list[Row]:
    from imunav import ahrs as A

    acc, gyr, mag, t = data["acc_b"], data["gyro_b"], data["mag_b"], data["stamp_s"]
    n = t.shape[0]
    warm = timed(A.warm_up)
    sub = _ahrs_lib_subset(n, quick)
    fsub = min(n, 50_000 if quick else 200_000)
    have_ahrs, have_fusion = _have("ahrs"), _have("imufusion")
    rows: list[Row] = []

    def ours(fn, use_mag: bool, **kw):
        m = mag if use_mag else None
        s = best_of(lambda: fn(acc, gyr, m, t, **kw), repeat)
        s_yaw = best_of(lambda: fn(acc, gyr, m, t, **kw).yaw, repeat)
        s_ypr = best_of(lambda: fn(acc, gyr, m, t, **kw).ypr, repeat)
        return s, s_yaw, s_ypr

    cases = [
        ("AHRS Madgwick MARG", A.madgwick, True, "Madgwick", {"gain": 0.1}),
        ("AHRS Madgwick IMU-only", A.madgwick, False, "Madgwick", {"gain": 0.1}),
        ("AHRS Mahony MARG", A.mahony, True, "Mahony", {"k_P": 1.0, "k_I": 0.3}),
        ("AHRS Mahony IMU-only", A.mahony, False, "Mahony", {"k_P": 1.0, "k_I": 0.3}),
        ("AHRS complementary MARG", A.tilt_complementary, True, "Complementary", {"gain": 0.9}),
        # the same filter as imufusion's: Mahony with its heading-only magnetometer feedback
        ("AHRS Fusion (imufusion's filter)", A.mahony, True, None, {}),
    ]
    fusion_same = A.MahonySettings(kp=0.5, ki=0.0, mag_feedback="heading")
    g = 9.80665
    for task, fn, use_mag, ref_name, ref_kw in cases:
        kw_ours = {"settings": fusion_same} if ref_name is None else {}
        s, s_yaw, s_ypr = ours(fn, use_mag, **kw_ours)
        refs = []
        if have_ahrs and ref_name is not None:
            import ahrs.filters as af

            cls = getattr(af, ref_name)
            kw = dict(gyr=gyr[:sub], acc=acc[:sub], frequency=FS, **ref_kw)
            if use_mag:
                kw["mag"] = mag[:sub]
            sec = _timed(lambda cls=cls, kw=kw: cls(**kw))
            refs.append((f"ahrs {_version('ahrs')} {ref_name}", sec, sub, "batch constructor"))
        if have_fusion:
            gd, ag = np.degrees(gyr[:fsub]), -acc[:fsub] / g
            mu = mag[:fsub] * 1e6
            sec = _timed(lambda gd=gd, ag=ag, mu=mu, um=use_mag: _fusion_loop(gd, ag, mu, um))
            refs.append(
                (
                    f"imufusion {_version('imufusion')} per-sample loop",
                    sec,
                    fsub,
                    "update + get_quaternion; "
                    + ("the same filter" if ref_name is None else "Fusion AHRS, its own filter"),
                )
            )
        note = (
            f"quaternions; with yaw {n / s_yaw.cpu / 1e6:.1f} M/s, with yaw/pitch/roll "
            f"{n / s_ypr.cpu / 1e6:.1f} M/s (cpu)"
        )
        name = "imunav " + fn.__name__ + ("(mag_feedback='heading')" if ref_name is None else "")
        rows += _rows_for(task, n, (name, s, n, note), refs)
    rows.append(
        Row(
            "AHRS compile / cache load",
            "imunav.ahrs.warm_up()",
            1,
            warm,
            1,
            note="first call of the process: numba cache load (compile if no cache)",
            cpu_seconds=warm.cpu,
        )
    )
    return rows


# ----------------------------------------------------------------------------- heading


def bench_heading(data: dict[str, np.ndarray], quick: bool, repeat: int) -> list[Row]:
    """imunav.heading's complementary heading filter (the heading engineer's) vs ahrs."""
    rows: list[Row] = []
    try:
        from imunav import heading as H
    except ImportError:
        return rows
    t, gyr, mag, acc = data["stamp_s"], data["gyro_b"], data["mag_b"], data["acc_b"]
    n = t.shape[0]
    ym = H.mag_yaw(mag)
    yg = H.gyro_yaw(t, gyr[:, 2], float(ym[0]))
    H.complementary(ym[:100], yg[:100], FS, 0.01)  # warm
    s_cf = best_of(lambda: H.complementary(ym, yg, FS, 0.01), repeat)
    s_all = best_of(
        lambda: H.complementary(H.mag_yaw(mag), H.gyro_yaw(t, gyr[:, 2], float(ym[0])), FS, 0.01),
        repeat,
    )
    refs = []
    if _have("ahrs"):
        from ahrs.filters import Complementary

        sub = min(n, 10_000 if quick else 200_000)
        sec = _timed(
            lambda: Complementary(
                gyr=gyr[:sub], acc=-acc[:sub], mag=mag[:sub], frequency=FS, gain=0.99
            )
        )
        refs.append(
            (
                f"ahrs {_version('ahrs')} Complementary",
                sec,
                sub,
                "Euler-angle blend of gyro and accel/mag angles",
            )
        )
    if _have("filterpy"):
        sub = min(n, 5_000 if quick else 20_000)
        zs = np.unwrap(ym[:sub])
        gz = gyr[:sub, 2]
        dt = 1.0 / FS

        def kf_run():
            from filterpy.kalman import KalmanFilter

            kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
            kf.x = np.array([[zs[0]], [0.0]])
            kf.F = np.array([[1.0, -dt], [0.0, 1.0]])
            kf.B = np.array([[dt], [0.0]])
            kf.H = np.array([[1.0, 0.0]])
            kf.P *= 0.1
            kf.Q = np.diag([(0.01 * dt) ** 2, (1e-4 * dt) ** 2])
            kf.R *= np.radians(5.0) ** 2
            out = np.empty(sub)
            for k in range(sub):
                kf.predict(u=gz[k])
                kf.update(zs[k])
                out[k] = kf.x[0, 0]
            return out

        refs.append(
            (
                f"filterpy {_version('filterpy')} KalmanFilter loop",
                _timed(kf_run),
                sub,
                "2 states (yaw, gyro bias): predict + update per sample",
            )
        )
    rows += _rows_for(
        "heading: complementary filter",
        n,
        (
            "imunav.heading.complementary",
            s_cf,
            n,
            f"first-order, causal; with mag_yaw + gyro_yaw: {n / s_all.cpu / 1e6:.1f} M/s (cpu)",
        ),
        refs,
    )
    return rows


# ----------------------------------------------------------------------------- import


def _bench_import_module():
    here = Path(__file__).resolve().parent
    spec = importlib.util.spec_from_file_location("bench_import", here / "bench_import.py")
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return (
        mod if all(hasattr(mod, k) for k in ("make_bag", "bench_rosbags", "bench_imunav")) else None
    )


def bench_import(n: int, quick: bool) -> list[Row]:
    """imunav.io.load vs rosbags per-message deserialisation, MCAP of custom VN-100 messages
    (bags written with benchmarks/bench_import.py's make_bag)."""
    bi = _bench_import_module()
    if bi is None or not _have("imunav.io"):
        return []
    sub = min(n, 20_000 if quick else 100_000)
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "full").mkdir()
        (Path(tmp) / "sub").mkdir()
        tw = time.perf_counter()
        big = bi.make_bag(Path(tmp) / "full", "mcap", n)
        t_write = time.perf_counter() - tw
        small = bi.make_bag(Path(tmp) / "sub", "mcap", sub)
        bi.bench_imunav(small)  # warm (numba cache, imports)
        # their functions return (wall s, [cpu s,] count); wrapped to time them either way
        box: list = []
        s_ours = timed(lambda: box.append(bi.bench_imunav(big)))
        s_raw = timed(lambda: box.append(bi.bench_rosbags(small, False)))
        s_de = timed(lambda: box.append(bi.bench_rosbags(small, True)))
        got, m_raw, m_de = (int(b[-1]) for b in box)
    rows += _rows_for(
        "import: MCAP custom IMU messages",
        n,
        ("imunav.io.load (full Recording)", s_ours, got, "decode + clocks + units + cleaning"),
        [
            (
                f"rosbags {_version('rosbags')} deserialise per message",
                s_de,
                m_de,
                "AnyReader.messages + deserialize",
            ),
            (
                f"rosbags {_version('rosbags')} raw iteration (no decode)",
                s_raw,
                m_raw,
                "reading only",
            ),
        ],
    )
    rows.append(
        Row(
            "import: MCAP custom IMU messages",
            "(writing the bag with rosbags)",
            n,
            t_write,
            n,
            note="setup, not compared",
        )
    )
    return rows + bench_import_drive(quick)


def bench_import_drive(quick: bool) -> list[Row]:
    """Bags as users have them (benchmarks/_drivebags.py): a one-hour 40 Hz drive (60 s
    with --quick) written by rosbags with strings, interleaved GPS and -a topics, in every
    format (three with --quick): imunav.io.load against rosbags deserialising the IMU and
    GPS messages, the numbers compared bit for bit."""
    bi = _bench_import_module()
    if bi is None or not hasattr(bi, "drive_table"):
        return []
    seconds = 60.0 if quick else 3600.0
    formats = ("mcap", "sqlite3", "ros1") if quick else None
    with tempfile.TemporaryDirectory() as tmp:
        table = bi.drive_table(Path(tmp), seconds, formats, repeat=1 if quick else 2,
                               progress=lambda _line: None)
    rows: list[Row] = []
    for r in table:
        task = f"import: {seconds / 60:g} min drive, {r['format']}"
        same = "identical numbers" if r["same"] else "NUMBERS DIFFER from rosbags"
        rows += _rows_for(
            task,
            r["messages"],
            ("imunav.io.load (full Recording)", Seconds(r["imunav_s"], r["imunav_cpu_s"]),
             r["messages"], f"{r['mb']:.0f} MB, /imu + /gps + -a topics; {same}"),
            [(f"rosbags {_version('rosbags')} deserialise /imu + /gps",
              Seconds(r["rosbags_s"], r["rosbags_cpu_s"]), r["messages"],
              "AnyReader.messages(connections) + deserialize")],
        )
    return rows


def bench_commands(quick: bool) -> list[Row]:
    """``imunav allan`` of 2 h at rest and ``imunav analyze`` of a one-hour drive with its
    circles run, as users start them (new processes, warm numba cache), MCAP bags written
    by rosbags; the import part measured in-process on the same bags. Not with --quick
    (minutes of bag writing)."""
    bi = _bench_import_module()
    if quick or bi is None or not hasattr(bi, "commands_table"):
        return []
    with tempfile.TemporaryDirectory() as tmp:
        table = bi.commands_table(Path(tmp), 3600.0, 7200.0, progress=lambda _line: None)
    rows = []
    for r in table:
        rows.append(Row(f"command: {r['command']}", "imunav (end to end, wall)", 1,
                        r["total_s"], 1, note=f"{r['what']}; cpu {r['total_cpu_s']:.2f} s",
                        cpu_seconds=r["total_cpu_s"]))
        rows.append(Row(f"command: {r['command']}", "  of which import (imunav.io.load)", 1,
                        r["import_s"], 1, note="in-process, same bags", cpu_seconds=r["import_cpu_s"]))
        for label, w, c in r.get("parts", ()):
            rows.append(Row(f"command: {r['command']}", f"  part: {label}", 1, max(w, 1e-9), 1,
                            note="fresh process, warm cache", cpu_seconds=c))
    return rows


# ----------------------------------------------------------------------------- parse


def _pynmea2_vnymr():
    import pynmea2

    if "YMR" not in pynmea2.TalkerSentence.sentence_types:

        class YMR(pynmea2.TalkerSentence):  # registers itself with pynmea2
            fields = tuple(
                (name, name.lower().replace(" ", "_"), float)
                for name in (
                    "Yaw",
                    "Pitch",
                    "Roll",
                    "Mag X",
                    "Mag Y",
                    "Mag Z",
                    "Accel X",
                    "Accel Y",
                    "Accel Z",
                    "Gyro X",
                    "Gyro Y",
                    "Gyro Z",
                )
            )

        del YMR
    return pynmea2


def bench_parse(data: dict[str, np.ndarray], quick: bool, repeat: int) -> list[Row]:
    """$VNYMR block parser vs pynmea2 (with a YMR sentence class, as labs write it) and
    imunav's NMEA GGA parser vs pynmea2."""
    try:
        from imunav.protocol import nmea, vn100
    except ImportError:
        return []
    n = data["stamp_s"].shape[0]
    ypr = np.column_stack([data["yaw"], data["pitch"], data["roll"]])
    lines = vn100.format_vnymr_block(ypr, data["mag_b"], data["acc_b"], data["gyro_b"])
    vn100.parse_vnymr_block(lines[:100])  # warm
    s_ours = best_of(lambda: vn100.parse_vnymr_block(lines), repeat)
    blob = ("\r\n".join(lines) + "\r\n").encode("ascii")
    s_text = best_of(lambda: vn100.parse_vnymr_text(blob), repeat)
    refs = []
    sub = min(n, 10_000 if quick else 100_000)
    if _have("pynmea2"):
        p2 = _pynmea2_vnymr()

        def p2_run():
            out = np.empty((sub, 12))
            for i in range(sub):
                msg = p2.parse(lines[i], check=True)
                out[i] = [float(x) for x in msg.data]
            return out

        refs.append(
            (
                f"pynmea2 {_version('pynmea2')} parse + float()",
                _timed(p2_run),
                sub,
                "per line, checksum checked",
            )
        )
    rows = _rows_for(
        "parse: $VNYMR lines",
        n,
        (
            "imunav protocol.vn100.parse_vnymr_block",
            s_ours,
            n,
            f"list of str; from the log's bytes: {n / s_text.cpu / 1e6:.2f} M/s (cpu)",
        ),
        refs,
    )
    # GGA: GPS logs are small, but the comparison is the same kind
    ng = min(n, 5_000 if quick else 100_000)
    lat = 42.3371 + 1e-5 * np.arange(ng)
    gga = [nmea.format_gga(float(i % 86400), float(lat[i]), -71.0895) for i in range(ng)]
    s_g = best_of(lambda: nmea.parse_nmea_block(gga), repeat)
    refs = []
    if _have("pynmea2"):
        import pynmea2

        def p2_gga():
            for line in gga:
                m = pynmea2.parse(line, check=True)
                _ = (m.latitude, m.longitude, float(m.altitude or "nan"))

        refs.append(
            (f"pynmea2 {_version('pynmea2')} parse + lat/lon", _timed(p2_gga), ng, "per line")
        )
    rows += _rows_for(
        "parse: $GPGGA lines",
        ng,
        ("imunav protocol.nmea.parse_nmea_block", s_g, ng, "block of lines -> arrays"),
        refs,
    )
    return rows


# ----------------------------------------------------------------------------- allan


def bench_allan(data: dict[str, np.ndarray], repeat: int) -> list[Row]:
    try:
        from imunav.allan import allan_deviation
    except ImportError:
        return []
    x = data["gyro_b"][:, 2] - np.mean(data["gyro_b"][:, 2])
    n = x.shape[0]
    m = 2 ** np.arange(int(np.log2((n - 1) // 2)) + 1)
    taus = m / FS
    allan_deviation(x[:1000], FS, taus[:4])  # warm
    s_ours = best_of(lambda: allan_deviation(x, FS, taus), repeat)
    refs = []
    if _have("allantools"):
        import allantools

        ours = allan_deviation(x, FS, taus)
        t2, ad, _, _ = allantools.oadev(x, rate=FS, data_type="freq", taus=taus)
        d = np.asarray(ours.adev)
        agree = ""
        if d.shape == np.shape(ad):
            agree = f"max rel. diff {np.max(np.abs(d / ad - 1)):.1e}"
        s_ref = best_of(lambda: allantools.oadev(x, rate=FS, data_type="freq", taus=taus), repeat)
        refs.append(
            (
                f"allantools {_version('allantools')} oadev",
                s_ref,
                n,
                f"same octave taus; {agree}".rstrip("; "),
            )
        )
    return _rows_for(
        "allan: overlapping ADEV, 1 axis",
        n,
        ("imunav.allan.allan_deviation", s_ours, n, f"{len(taus)} octave taus"),
        refs,
    )


# ----------------------------------------------------------------------------- analyze


def bench_analyze(n: int, repeat: int = 3) -> list[Row]:
    """imunav.analyze.analyze on a simulated circles run and an N-sample simulated drive,
    at 200 Hz (N/200 s, a fix a second) and at the lab's 40 Hz (N/40 s: 5x the GPS fixes)."""
    try:
        from imunav.analyze import analyze
        from imunav.sim import get_scenario, simulate
    except ImportError:
        return []
    circles = simulate("circles", seed=0, rate_hz=FS)
    rows: list[Row] = []
    for rate in (200.0, 40.0):
        drive = simulate(get_scenario("driving", duration_s=n / rate), seed=1, rate_hz=rate)
        rows += _bench_analyze_one(analyze, circles.recording, drive.recording, rate, repeat)
        del drive
    return rows


def _bench_analyze_one(analyze, circles, drive, rate: float, repeat: int) -> list[Row]:
    imu = drive.imu
    nd = len(imu)
    in_bytes = sum(
        a.nbytes for a in (imu.stamp_s, imu.acc_b, imu.gyro_b, imu.mag_b) if a is not None
    )
    task = f"analyze: whole analysis, {rate:.0f} Hz"
    analyze(circles, drive)  # warm-up: imports, numba caches
    box = []
    runs = [timed(lambda: box.append(analyze(circles, drive))) for _ in range(max(repeat, 1))]
    best = int(np.argmin(runs))  # the best of `repeat` runs (and its stages)
    total = runs[best]
    res = box[best]
    box.clear()
    # memory of one more (warm) run: everything the analysis allocates, at its peak, and
    # what its result keeps (start-up allocations such as compiling are not counted); in
    # one process (IMUNAV_FORK=0): the fusion stage forked to the second core would
    # allocate in a process tracemalloc does not see
    fork_env = os.environ.get("IMUNAV_FORK")
    os.environ["IMUNAV_FORK"] = "0"
    try:
        # warm in this process first: the runs above ran the fusion forked, so this
        # process has not loaded its kernels (numba's loading would be traced)
        analyze(circles, drive)
        tracemalloc.start()
        kept = [None]
        t_mem = timed(lambda: kept.__setitem__(0, analyze(circles, drive)))
        retained, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    finally:
        if fork_env is None:
            os.environ.pop("IMUNAV_FORK", None)
        else:
            os.environ["IMUNAV_FORK"] = fork_env
    kept.clear()
    rows = [
        Row(
            task,
            "imunav.analyze.analyze",
            nd,
            total,
            nd,
            note=f"simulated drive, {nd / rate / 3600:.1f} h, {len(drive.gps):,} GPS fixes, "
            f"+ circles run; after start-up, best of {len(runs)}",
            cpu_seconds=total.cpu,
        ),
        Row(
            task,
            "  memory (tracemalloc, a warm run, one process)",
            nd,
            t_mem,
            nd,
            note=f"IMU input {in_bytes / 1e6:.0f} MB; the analysis allocates at most "
            f"{peak / 1e6:.0f} MB = {peak / in_bytes:.1f}x input, its result keeps "
            f"{retained / 1e6:.0f} MB = {retained / in_bytes:.1f}x",
            cpu_seconds=t_mem.cpu,
        ),
    ]
    for st in getattr(res, "stages", ()):
        if st.seconds > 0.005 * total:
            rows.append(
                Row(
                    task,
                    f"  stage {st.key} ({st.state})",
                    nd,
                    st.seconds,
                    nd,
                    note="part of the line above",
                )
            )
    return rows


# ----------------------------------------------------------------------------- memory


def bench_fusion(n: int, quick: bool, repeat: int) -> list[Row]:
    """GPS/INS filter + RTS smoother, the outage test, a filterpy EKF (bench_fusion.py)."""
    here = Path(__file__).resolve().parent
    spec = importlib.util.spec_from_file_location("bench_fusion", here / "bench_fusion.py")
    if spec is None or spec.loader is None or not _have("imunav.fusion"):
        return []
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.fusion_rows(n, quick, repeat)


def bench_memory(n: int) -> list[Row]:
    """tracemalloc peak of one Madgwick MARG run vs the input size, at N/10 and N."""
    from imunav import ahrs as A

    rows = []
    for size in sorted({max(n // 10, 1000), n}):
        d = make_imu_arrays(size, FS, seed=3)
        in_bytes = sum(d[k].nbytes for k in ("stamp_s", "acc_b", "gyro_b", "mag_b"))
        A.madgwick(d["acc_b"][:10], d["gyro_b"][:10], d["mag_b"][:10], d["stamp_s"][:10])
        tracemalloc.start()
        sec = timed(lambda d=d: A.madgwick(d["acc_b"], d["gyro_b"], d["mag_b"], d["stamp_s"]).yaw)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rows.append(
            Row(
                "memory: Madgwick MARG + yaw",
                "imunav (tracemalloc peak)",
                size,
                sec,
                size,
                note=f"input {in_bytes / 1e6:.1f} MB, peak new {peak / 1e6:.1f} MB "
                f"= {peak / in_bytes:.2f}x input (output: quat + yaw)",
                cpu_seconds=sec.cpu,
            )
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rows.append(
        Row(
            "memory: process",
            "peak RSS of this benchmark run",
            n,
            0.0,
            n,
            note=f"{rss:.0f} MB (all sections, Python + numba + libraries)",
        )
    )
    return rows


# ----------------------------------------------------------------------------- coldstart


def bench_coldstart(quick: bool, repeat: int) -> list[Row]:
    """``imunav demo`` from an empty numba cache (fresh process) next to a warm one, and the
    report/files writing time of the demo and of a one-hour drive, and (not ``quick``) a
    fresh clone's ``pip install -e`` and first demo (bench_coldstart.py; ``quick``: no
    one-process cold row, no fresh install and no one-hour drive)."""
    import bench_coldstart as bc

    rows = bc.bench_demo_cold_warm(1 if quick else repeat, serial=not quick)
    if not quick:  # a fresh clone's pip install -e, with and without the kernel build
        rows += bc.bench_fresh_install()
    return rows + bc.bench_report(1 if quick else repeat, hour=not quick)


# ----------------------------------------------------------------------------- driver


def run_all(
    n: int = 1_000_000,
    *,
    quick: bool = False,
    only: Iterable[str] | None = None,
    repeat: int = 3,
    progress: Callable[[str], None] | None = None,
) -> list[Row]:
    """Every section's rows (``only``: a subset of :data:`SECTIONS`)."""
    want = set(only) if only else set(SECTIONS)
    unknown = want - set(SECTIONS)
    if unknown:
        raise ValueError(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")
    data = make_imu_arrays(n, FS)
    rows: list[Row] = []
    steps: list[tuple[str, Callable[[], list[Row]]]] = [
        ("floor", lambda: bench_floor(data, repeat)),
        ("ahrs", lambda: bench_ahrs(data, quick, repeat)),
        ("heading", lambda: bench_heading(data, quick, repeat)),
        ("import", lambda: bench_import(n, quick)),
        ("parse", lambda: bench_parse(data, quick, repeat)),
        ("allan", lambda: bench_allan(data, repeat)),
        ("analyze", lambda: bench_analyze(n, repeat)),
        ("commands", lambda: bench_commands(quick)),
        ("coldstart", lambda: bench_coldstart(quick, repeat)),
        ("fusion", lambda: bench_fusion(n, quick, repeat)),
        ("memory", lambda: bench_memory(n)),
    ]
    for key, fn in steps:
        if key not in want:
            continue
        if progress:
            progress(key)
        try:
            rows += fn()
        except Exception as err:  # noqa: BLE001 - one broken section must not hide the rest
            rows.append(Row(key, "FAILED", n, float("nan"), n, note=f"{type(err).__name__}: {err}"))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="samples (default 1,000,000)")
    ap.add_argument("--quick", action="store_true", help="100,000 samples, smaller subsets")
    ap.add_argument("--only", default="", help=f"comma-separated sections of {','.join(SECTIONS)}")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = ap.parse_args(argv)
    n = args.n or (100_000 if args.quick else 1_000_000)
    only = [s for s in args.only.split(",") if s] or None
    t0 = time.perf_counter()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = run_all(
        n,
        quick=args.quick,
        only=only,
        repeat=args.repeat,
        progress=lambda k: print(f"... {k}", file=sys.stderr, flush=True),
    )
    print(
        f"imunav benchmarks: N = {n:,} samples ({FS:.0f} Hz stream), {os.cpu_count()} CPUs, "
        f"load average {load:.1f} at start\n"
        "rate = items per wall-clock second; cpu rate = items per CPU second of this process "
        "(the code's own cost on a shared machine);\n'imunav x' = how many times faster "
        "imunav is (CPU time ratio)"
    )
    print(format_table(rows))
    print(
        f"\n(total {time.perf_counter() - t0:.0f} s; Python {sys.version.split()[0]}, "
        f"numpy {np.__version__})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

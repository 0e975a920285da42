"""The compiled bag readers against rosbags, on bags as users have them.

Bags written by rosbags' writers (ROS 1 plain / bz2 / lz4 chunks, ROS 2 MCAP plain / zstd
chunks, sqlite3) and by the mcap library's writer (lz4 chunks), with the layouts
``rosbag record -a`` / ``ros2 bag record -a`` produce: the VN-100 driver's custom message
with a ``$VNYMR`` string whose length follows the digits, the GPS driver's custom message
interleaved at 1 Hz, /rosout, /tf (variable-size struct sequences), /tf_static. Oracles:
rosbags' own reader (payload bytes and log times of every message of every topic) and
rosbags' deserialiser (every leaf field of the IMU and GPS messages, and the numbers of
the imported Recording). The sqlite3 walk also on a re-paged file (1 KiB pages: a deeper
B-tree and payloads on overflow pages) and with a write-ahead log beside the file.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from imunav.io import load
from imunav.io._bag import classify
from imunav.io._bulk import BulkUnsupported, StrColumn, decode_bulk

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import _drivebags as D  # noqa: E402

SECONDS = 120.0  # ~3.5 MB of messages: several 1 MiB chunks


@pytest.fixture(scope="module")
def drive():
    from imunav.sim import get_scenario, simulate

    return simulate(get_scenario("driving", duration_s=SECONDS), seed=5, rate_hz=40.0).recording


@pytest.fixture(scope="module")
def messages(drive):
    return {ros1: D.drive_messages(drive, ros1) for ros1 in (False, True)}


@pytest.fixture(scope="module")
def bags(messages, tmp_path_factory):
    folder = tmp_path_factory.mktemp("drivebags")
    return {f: D.write_messages(folder, f, messages[f.startswith("ros1")]) for f in D.FORMATS}


def _rosbags(path: Path):
    """topic -> [(log ns, raw bytes, deserialised message)] and the typestore used."""
    from rosbags.highlevel import AnyReader

    ros1 = path.suffix == ".bag"
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=D.typestore(ros1)) as r:
        for c, t, raw in r.messages():
            msg = r.deserialize(raw, c.msgtype) if c.topic in ("/imu", "/gps") else None
            out.setdefault(c.topic, []).append((t, bytes(raw), msg))
    return out


def _fast_payloads(path: Path):
    """topic -> (Payloads, log ns) from imunav's compiled reader of that format."""
    from imunav.io._bag import _FastDb3, _FastMcap, _FastRos1, _plain_db3_files, _plain_mcap_files

    if path.suffix == ".bag":
        return _FastRos1(path, []).payloads
    if mcaps := _plain_mcap_files(path):
        return _FastMcap(mcaps, []).payloads
    fast = _FastDb3.open(_plain_db3_files(path))
    assert fast is not None, "the sqlite3 walk declined a plain rosbags-written file"
    return fast.payloads


def _field(msg, path: str):
    for p in path.split("."):
        msg = msg[int(p)] if p.isdigit() else getattr(msg, p)
    return msg


@pytest.mark.parametrize("fmt", D.FORMATS)
def test_payloads_and_log_times_match_rosbags(bags, fmt: str) -> None:
    ref = _rosbags(bags[fmt])
    got = _fast_payloads(bags[fmt])
    assert set(got) == set(ref)
    assert {"/imu", "/gps", "/rosout", "/tf", "/tf_static"} <= set(ref)
    for topic, rows in ref.items():
        pay, t = got[topic]
        assert len(pay) == len(rows), topic
        np.testing.assert_array_equal(t, [r[0] for r in rows], err_msg=topic)
        assert [pay.raw(i) for i in range(len(pay))] == [r[1] for r in rows], topic
    sizes = {len(r[1]) for r in ref["/imu"]}
    assert len(sizes) > 3, "the $VNYMR strings should make the IMU messages of many sizes"


@pytest.mark.parametrize("fmt", D.FORMATS)
def test_every_field_equals_rosbags_deserialisation(bags, fmt: str) -> None:
    ros1 = fmt.startswith("ros1")
    ref = _rosbags(bags[fmt])
    got = _fast_payloads(bags[fmt])
    fd = D.typestore(ros1).fielddefs
    for topic, msgtype in (("/imu", D.VN_TYPE), ("/gps", D.GPS_TYPE)):
        pay, _ = got[topic]
        paths, roles, strings = classify(fd, msgtype)
        assert roles, topic
        cols = decode_bulk(pay, fd, msgtype, cdr=not ros1)
        msgs = [r[2] for r in ref[topic]]
        for path, _typ in paths:
            want = [_field(m, path) for m in msgs]
            col = cols[path]
            if isinstance(col, StrColumn):
                assert col.tolist() == want, (topic, path)
            else:
                np.testing.assert_array_equal(np.asarray(col), np.asarray(want), err_msg=f"{topic} {path}")
    with pytest.raises(BulkUnsupported):  # /tf: a sequence of variable-size structs
        tf, _ = got["/tf"]
        decode_bulk(tf, fd, "tf2_msgs/msg/TFMessage", cdr=not ros1)


@pytest.mark.parametrize("fmt", D.FORMATS)
def test_imported_recording_equals_rosbags_values(bags, drive, fmt: str) -> None:
    ref = _rosbags(bags[fmt])
    rec = load(bags[fmt])
    imu = [r[2] for r in ref["/imu"]]
    gps = [r[2] for r in ref["/gps"]]

    def vec(msgs, path):
        return np.array([[_field(m, f"{path}.{a}") for a in "xyz"] for m in msgs])

    np.testing.assert_array_equal(rec.imu.acc_b, vec(imu, "imu.linear_acceleration"))
    np.testing.assert_array_equal(rec.imu.gyro_b, vec(imu, "imu.angular_velocity"))
    np.testing.assert_array_equal(rec.imu.mag_b, vec(imu, "mag_field.magnetic_field"))
    np.testing.assert_array_equal(rec.imu.header_stamp_ns, [m.header.stamp.sec * 10**9
                                                            + m.header.stamp.nanosec for m in imu])
    np.testing.assert_array_equal(rec.imu.receive_stamp_ns, [r[0] for r in ref["/imu"]])
    for attr, name in (("lat_deg", "latitude"), ("lon_deg", "longitude"), ("alt_m", "altitude")):
        np.testing.assert_array_equal(getattr(rec.gps, attr), [getattr(m, name) for m in gps])
    assert len(rec.imu) == len(drive.imu) and len(rec.gps) == len(drive.gps)


def _string_msgs(n: int, seed: int, t0_ns: int) -> list[tuple[str, str, int, bytes]]:
    """std_msgs/String messages of 0 to 12 kB (on overflow pages of any page size)."""
    s = D.typestore(False)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        k = int(rng.choice([0, 5, 300, 1500, 4000, 12_000]))
        text = "".join(chr(65 + (i + j) % 26) for j in range(k))
        msg = s.types["std_msgs/msg/String"](data=text)
        out.append(("/big", "std_msgs/msg/String", t0_ns + i * 37_000_000,
                    bytes(s.serialize_cdr(msg, "std_msgs/msg/String"))))
    return out


def test_sqlite3_walk_overflow_pages_and_deep_tree(messages, tmp_path: Path) -> None:
    from imunav.io._db3fast import read_db3_payloads

    first = messages[False][:3000]
    msgs = sorted(first + _string_msgs(200, 1, first[0][2]), key=lambda m: m[2])
    bag = D.write_messages(tmp_path, "sqlite3", msgs)
    db = next(bag.glob("*.db3"))
    con = sqlite3.connect(db)
    con.execute("PRAGMA page_size=1024")
    con.execute("VACUUM")  # rewrites the file with 1 KiB pages
    con.close()
    assert db.read_bytes()[16:18] == (1024).to_bytes(2, "big")
    got = read_db3_payloads(db)
    assert got is not None
    pays, topics = got
    ref = _rosbags(bag)
    assert {t.name for t in topics} == set(ref)
    for topic, rows in ref.items():
        pay, t = pays[topic]
        np.testing.assert_array_equal(t, [r[0] for r in rows])
        assert [pay.raw(i) for i in range(len(pay))] == [r[1] for r in rows], topic
    assert max(len(r[1]) for r in ref["/big"]) > 4 * 1024


def test_sqlite3_with_write_ahead_log_read_by_sqlite(messages, tmp_path: Path) -> None:
    """A recording killed before its log was checkpointed: the rows in the -wal file exist
    only for sqlite; the walk steps aside and nothing is lost."""
    from imunav.io._db3fast import read_db3_payloads

    bag = D.write_messages(tmp_path, "sqlite3", messages[False][:2000])
    db = next(bag.glob("*.db3"))
    n0 = sqlite3.connect(db).execute("SELECT count(*) FROM messages").fetchone()[0]
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA wal_autocheckpoint=0")
    tid, ts, data = con.execute("SELECT topic_id, timestamp, data FROM messages WHERE topic_id = "
                                "(SELECT id FROM topics WHERE name = '/imu') ORDER BY timestamp "
                                "DESC LIMIT 1").fetchone()
    sec, nsec = struct.unpack_from("<iI", data, 4)  # CDR: header.stamp after the 4-byte header
    ns = sec * 10**9 + nsec + 25_000_000
    data = data[:4] + struct.pack("<iI", ns // 10**9, ns % 10**9) + data[12:]
    con.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                (tid, ts + 25_000_000, data))
    con.commit()
    killed = tmp_path / "killed"
    killed.mkdir()
    for f in bag.iterdir():  # a copy taken while the recorder still holds the log
        shutil.copy(f, killed / f.name)
    shutil.copy(db.with_name(db.name + "-wal"), killed / (db.name + "-wal"))
    con.close()
    from imunav.io._db3fast import _tables, _walk_file

    kdb = killed / db.name
    root, count, topics = _tables(kdb)
    assert count == 2001 and _walk_file(kdb, root, count, topics) is None
    assert len(read_db3_payloads(kdb)[0]["/imu"][0]) == sum(1 for m in messages[False][:2000]
                                                             if m[0] == "/imu") + 1
    rec = load(killed)
    n_imu = sum(1 for m in messages[False][:2000] if m[0] == "/imu")
    assert len(rec.imu) == n_imu + 1
    assert rec.imu.header_stamp_ns[-1] == ns
    assert n0 == 2000

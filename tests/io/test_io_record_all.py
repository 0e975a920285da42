"""Bags as `rosbag record -a` / `ros2 bag record -a` write them: the sensors next to /rosout,
/rosout_agg, /tf, /tf_static, /diagnostics (and /parameter_events in ROS 2), built with
rosbags' writers in all three storages; no topic of any type breaks the import of the
others, and every topic is named in `imunav info` with its type, count and use."""

from __future__ import annotations

import json
from pathlib import Path

import bagmaker as bm
import numpy as np
import pytest

from imunav.io import info_text, load

FORMATS = ["ros1", "sqlite3", "mcap"]


def _record_all_bag(tmp_path: Path, fmt: str, n: int = 400, m: int = 10):
    ros1 = fmt == "ros1"
    s = bm.store(ros1)
    truth = bm.imu_truth(n)
    g = bm.gps_truth(m)
    extra = bm.record_a_topics(s, ros1, truth.stamp_ns)
    # the -a topics interleaved with the sensors, first in the bag's connection list
    p = bm.write(tmp_path / "all", fmt, extra + [
        ("/vectornav", bm.VN_TYPE, s, bm.vn_msgs(s, ros1, truth), list(truth.stamp_ns + 300_000)),
        ("/gps", bm.GPS_TYPE, s, bm.gps_msgs(s, ros1, *g), list(g[0] + 400_000)),
    ])
    return p, truth, g, extra


@pytest.mark.parametrize("fmt", FORMATS)
def test_record_all_topics_do_not_break_the_import(tmp_path: Path, fmt: str) -> None:
    p, truth, (gstamp, lat, lon, alt), extra = _record_all_bag(tmp_path, fmt)
    rec = load(p)
    np.testing.assert_array_equal(rec.imu.acc_b, truth.acc)
    np.testing.assert_array_equal(rec.imu.gyro_b, truth.gyro)
    np.testing.assert_allclose(rec.imu.mag_b, truth.mag_t, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(rec.imu.stamp_s, bm.exact_s(truth.stamp_ns))
    np.testing.assert_array_equal(rec.gps.lat_deg, lat)
    np.testing.assert_array_equal(rec.gps.lon_deg, lon)
    np.testing.assert_array_equal(rec.gps.stamp_s, bm.exact_s(gstamp))
    # every topic named, with its type, its message count and what was done with it
    by = {t.topic: t for t in rec.topics}
    assert by["/vectornav"].use == "imu" and by["/gps"].use == "gps"
    for topic, msgtype, _, msgs, _ in extra:
        t = by[topic]
        assert (t.msgtype, t.count, t.use) == (msgtype, len(msgs), "skipped"), t
        assert t.reason.startswith("not a sensor stream")
    text = info_text(rec)
    for topic, msgtype, _, msgs, _ in extra:
        assert f"{topic}  {msgtype}  {len(msgs)} msgs: skipped" in text
    if fmt != "ros1":
        assert "/parameter_events" in by


def test_info_cli_lists_topics_in_json(tmp_path: Path, capsys) -> None:
    from imunav.cli import main

    p, _, _, extra = _record_all_bag(tmp_path, "ros1", n=80, m=3)
    assert main(["info", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    got = {t["topic"]: (t["msgtype"], t["count"], t["use"]) for t in out["topics"]}
    assert got["/rosout"] == ("rosgraph_msgs/msg/Log", len(extra[0][3]), "skipped")
    assert got["/vectornav"][2] == "imu"


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_sensor_type_with_string_arrays_decoded_by_rosbags(tmp_path: Path, fmt: str) -> None:
    """A sensor message the bulk decoder cannot lay out (``string[]`` of varying length, as
    in rosgraph_msgs/Log) is still read, with rosbags' deserialiser, to the same numbers."""
    from rosbags.typesys import get_types_from_msg

    ros1 = fmt == "ros1"
    s = bm.store(ros1)
    s.register(get_types_from_msg(
        "std_msgs/Header header\nsensor_msgs/Imu imu\nsensor_msgs/MagneticField mag_field\n"
        "string[] flags\nstring vnymr_read\n", "lab/msg/ImuFlags"))
    T = s.types
    tr = bm.imu_truth(60)
    msgs = [T["lab/msg/ImuFlags"](header=m.header, imu=m.imu, mag_field=m.mag_field,
                                  flags=["sat"] * (i % 3), vnymr_read=m.vnymr_read)
            for i, m in enumerate(bm.vn_msgs(s, ros1, tr))]
    p = bm.write(tmp_path / "flags", fmt, [("/imu", "lab/msg/ImuFlags", s, msgs, list(tr.stamp_ns))]
                 + bm.record_a_topics(s, ros1, tr.stamp_ns))
    rec = load(p)
    np.testing.assert_array_equal(rec.imu.acc_b, tr.acc)
    np.testing.assert_allclose(rec.imu.mag_b, tr.mag_t, rtol=1e-15)
    np.testing.assert_allclose(rec.imu.ypr, tr.ypr, atol=1e-9)


def test_log_lines_quoting_sentences_are_not_streams(tmp_path: Path) -> None:
    """A custom log type (not a known infrastructure type) whose text quotes $GPGGA lines
    now and then is not taken for the GPS: a sentence stream has a sentence in most
    messages."""
    from rosbags.typesys import get_types_from_msg

    s = bm.store(False)
    s.register(get_types_from_msg("string text\nint32 level\n", "lab/msg/Note"))
    T = s.types
    tr = bm.imu_truth(40)
    notes = [T["lab/msg/Note"](text=("$GPGGA,1,2,3" if i % 3 == 0 else "fine"), level=i)
             for i in range(12)]
    p = bm.write(tmp_path / "notes", "mcap", [
        ("/imu", bm.VN_TYPE, s, bm.vn_msgs(s, False, tr), list(tr.stamp_ns)),
        ("/notes", "lab/msg/Note", s, notes, list(tr.stamp_ns[:12]))])
    rec = load(p)
    assert rec.gps is None
    t = {t.topic: t for t in rec.topics}["/notes"]
    assert t.use == "skipped" and t.count == 12


def test_unparsable_definition_of_one_topic_does_not_stop_the_others(tmp_path: Path) -> None:
    """A broken embedded definition (here: an MCAP schema that is not a .msg text) makes
    only its own topic unreadable, named with what to do."""
    from mcap.writer import Writer as McapWriter

    s = bm.store(False)
    tr = bm.imu_truth(40)
    p = tmp_path / "broken.mcap"
    with p.open("wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2")
        text = "std_msgs/Header header\nsensor_msgs/Imu imu\nsensor_msgs/MagneticField mag_field\nstring vnymr_read\n"
        good = w.register_schema(name=bm.VN_TYPE, encoding="ros2msg", data=text.encode())
        bad = w.register_schema(name="lab/msg/Broken", encoding="ros2msg",
                                data=b"float64 x y z ===\n}}}")
        c1 = w.register_channel(topic="/imu", message_encoding="cdr", schema_id=good)
        c2 = w.register_channel(topic="/broken", message_encoding="cdr", schema_id=bad)
        for i, m in enumerate(bm.vn_msgs(s, False, tr)):
            ns = int(tr.stamp_ns[i])
            w.add_message(channel_id=c1, log_time=ns, publish_time=ns, data=bytes(s.serialize_cdr(m, bm.VN_TYPE)))
            w.add_message(channel_id=c2, log_time=ns + 1, publish_time=ns + 1, data=b"\x00\x01\x00\x00abc")
        w.finish()
    rec = load(p)
    np.testing.assert_array_equal(rec.imu.acc_b, tr.acc)
    t = {t.topic: t for t in rec.topics}["/broken"]
    assert t.use == "skipped" and "--msg-dir" in t.reason and t.count == 40
    assert any("/broken" in w and "--msg-dir" in w for w in rec.warnings)

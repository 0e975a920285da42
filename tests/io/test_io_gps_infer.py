"""GPS messages without a definition: the fields inferred from the bytes (every byte of
every message decodes, latitude/longitude move like a car), or the exact --msg-dir asked."""

from __future__ import annotations

from pathlib import Path

import bagmaker as bm
import numpy as np
import pytest
from rosbags.typesys import get_types_from_msg

from imunav.errors import FormatError
from imunav.io import ImportOptions, load

ODD_GPS = ("std_msgs/Header header\nuint32 fix_id\nstring status_text\nfloat64 latitude\n"
           "float64 longitude\nfloat64 altitude\nuint8 sats\nint32 quality\nstring note\n"
           "float64 speed\n")
TYPE = "team7_gps/msg/Fix"


def _msgs(s, ros1: bool, m: int = 12):
    stamp, lat, lon, alt = bm.gps_truth(m)
    T = s.types
    msgs = [T[TYPE](header=bm.header(s, ros1, int(stamp[i]), "gps"), fix_id=i,
                    status_text=["ok", "fix", "3d fix"][i % 3], latitude=lat[i], longitude=lon[i],
                    altitude=alt[i], sats=7 + i % 3, quality=1, note="n" * (i % 4), speed=3.0)
            for i in range(m)]
    return msgs, stamp, lat, lon, alt


def _strip_mcap_schema(bag: Path) -> Path:
    """The bag's MCAP file rewritten with the schema's text removed (a recorder that did not
    store the definition)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = next(bag.glob("*.mcap"))
    out = bag.parent / "nodef.mcap"
    with src.open("rb") as f, out.open("wb") as g:
        r = make_reader(f)
        w = Writer(g)
        w.start(profile="ros2")
        ids: dict[int, int] = {}
        for schema, channel, msg in r.iter_messages():
            if channel.id not in ids:
                sid = w.register_schema(name=schema.name, encoding="ros2msg", data=b"")
                ids[channel.id] = w.register_channel(topic=channel.topic, message_encoding="cdr",
                                                     schema_id=sid)
            w.add_message(channel_id=ids[channel.id], log_time=msg.log_time,
                          publish_time=msg.publish_time, data=msg.data)
        w.finish()
    return out


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap"])
def test_gps_type_without_definition_inferred(tmp_path: Path, fmt: str) -> None:
    s = bm.store(False)
    s.register(get_types_from_msg(ODD_GPS, TYPE))
    msgs, stamp, lat, lon, alt = _msgs(s, False)
    tr = bm.imu_truth(200)
    p = bm.write(tmp_path / "b", fmt, [
        ("/imu", bm.VN_TYPE, s, bm.vn_msgs(s, False, tr), list(tr.stamp_ns)),
        ("/team7/fix", TYPE, s, msgs, list(stamp + 1000))], strip_defs=fmt == "sqlite3")
    if fmt == "mcap":
        p = _strip_mcap_schema(p)
    rec = load(p)
    np.testing.assert_array_equal(rec.gps.lat_deg, lat)
    np.testing.assert_array_equal(rec.gps.lon_deg, lon)
    np.testing.assert_array_equal(rec.gps.alt_m, alt)
    np.testing.assert_array_equal(rec.gps.stamp_s, bm.exact_s(stamp))
    assert any("inferred from the bytes" in w and "/team7/fix" in w for w in rec.warnings)
    # and the real definition, given, is used instead
    d = tmp_path / "msgs"
    d.mkdir()
    (d / "Fix.msg").write_text(ODD_GPS)
    rec = load(p, ImportOptions(msg_dir=str(d)))
    np.testing.assert_array_equal(rec.gps.lat_deg, lat)
    assert not any("inferred from the bytes" in w for w in rec.warnings)


def test_ros1_style_payloads_inferred(tmp_path: Path) -> None:
    """The tokeniser on ROS 1 serialisation (no alignment, no NUL) via the pure function."""
    from imunav.io._bulk import concat_payloads
    from imunav.io._layouts import infer_gps_layout

    s = bm.store(True)
    s.register(get_types_from_msg(ODD_GPS, TYPE))
    msgs, stamp, lat, lon, alt = _msgs(s, True)
    pay = concat_payloads([bytes(s.serialize_ros1(m, TYPE)) for m in msgs])
    fd, why = infer_gps_layout(pay, TYPE, False, stamp)
    names = [n for n, _ in fd[TYPE][1]]
    assert names[0] == "header" and "latitude" in names and "longitude" in names
    assert names.index("longitude") == names.index("latitude") + 1
    assert "altitude" in names and "every byte" in why


def test_non_gps_without_definition_names_the_msg_file(tmp_path: Path) -> None:
    """Doubles that do not move like a car (a quaternion, a constant) are not a GPS: the
    message says which .msg file --msg-dir must hold."""
    s = bm.store(False)
    s.register(get_types_from_msg("std_msgs/Header header\nfloat64 qx\nfloat64 qy\nfloat64 qz\n"
                                  "float64 qw\nstring label\n", "lab/msg/Pose"))
    T = s.types
    rng = np.random.default_rng(0)
    msgs = []
    for i in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        msgs.append(T["lab/msg/Pose"](header=bm.header(s, False, bm.T0_NS + i * 10**8), qx=q[0],
                                      qy=q[1], qz=q[2], qw=q[3], label="p"))
    p = bm.write(tmp_path / "pose", "sqlite3", [("/pose", "lab/msg/Pose", s, msgs,
                                                 [bm.T0_NS + i * 10**8 for i in range(20)])],
                 strip_defs=True)
    with pytest.raises(FormatError, match=r"--msg-dir.*Pose\.msg|Pose\.msg.*--msg-dir"):
        load(p)

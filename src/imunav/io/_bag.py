"""ROS 1 ``.bag`` and ROS 2 bags (directory, ``.db3``, ``.mcap``) with rosbags.

Streams are found by the structure of their message definitions, not by topic name:
any type with angular velocity / linear acceleration fields (nested ``sensor_msgs/Imu``
or flat), a magnetic field (nested or a separate ``sensor_msgs/MagneticField`` topic
paired by time), latitude/longitude fields in any capitalisation (``NavSatFix`` or a
custom GPS type), and raw ``$VNYMR`` / ``$GPGGA`` strings. A topic with the data in
message fields is preferred to raw strings of the same device (``imunav record`` writes
both): the strings, on the same or another topic, only fill what the fields lack
(yaw/pitch/roll, the magnetometer; HDOP, satellites, speed, course), paired by time; raw
NMEA gives one record per fix (the RMC merged into the GGA of its UTC second). Payloads
are decoded in bulk (:mod:`._bulk`), falling back to rosbags' per-message deserialiser.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError, StreamNotFoundError
from ..model import Recording
from . import _layouts
from ._assemble import column_stamp, gps_from_columns, imu_from_columns
from ._bulk import (
    BulkUnsupported,
    LayoutMismatch,
    Payloads,
    StrColumn,
    concat_payloads,
    decode_bulk,
    decode_slow,
    leaf_paths,
)
from ._db3fast import read_db3_rows as _read_db3
from ._names import match_gps, match_imu
from ._streams import build_gps, build_imu, pair_by_time
from .options import DEFAULT_OPTIONS, ImportOptions

__all__ = ["read_bag", "is_bag", "Topic", "classify"]


def is_bag(path: Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").exists() or any(path.glob("*.mcap")) or any(path.glob("*.db3"))
    return path.suffix in (".bag", ".db3", ".mcap")


@dataclass
class Topic:
    """One topic's connections, its field roles and (later) its raw payloads."""

    topic: str
    msgtype: str
    conns: list = field(default_factory=list)
    paths: list[tuple[str, str]] = field(default_factory=list)
    roles: dict[str, str] = field(default_factory=dict)
    """role -> dotted field path."""
    strings: list[str] = field(default_factory=list)
    kind: str | None = None
    """'imu', 'mag', 'gps' or None."""
    use: str = ""
    """What the import did with it (:attr:`imunav.model.TopicInfo.use`); '' until decided."""
    reason: str = ""
    """Why (a sentence), for ``imunav info``."""


# Types that `rosbag record -a` / `ros2 bag record -a` record next to the sensors and that
# never carry a sensor stream: named in `imunav info` as skipped, never decoded. (A log line
# may quote a raw $GPGGA a driver read: it is still not the GPS stream.)
_NOT_SENSOR = re.compile(
    r"^(rosgraph_msgs/(msg/)?(Log|Clock|TopicStatistics)|rcl_interfaces/|tf2_msgs/|tf/(msg/)?tfMessage"
    r"|diagnostic_msgs/|dynamic_reconfigure/|bond/|actionlib_msgs/|lifecycle_msgs/"
    r"|statistics_msgs/|visualization_msgs/|type_description_interfaces/|action_msgs/)"
)
_NOT_SENSOR_WHAT = (("Log", "ROS log messages"), ("Clock", "the simulated clock"),
                    ("tf", "coordinate frame transforms"), ("diagnostic", "diagnostics"),
                    ("Parameter", "parameter events"), ("rcl_interfaces", "ROS 2 middleware"),
                    ("", "ROS infrastructure"))


def not_sensor_reason(msgtype: str) -> str | None:
    """Why a type is never a sensor stream ('not a sensor stream: ROS log messages'), or
    None for a type that may be one."""
    if not _NOT_SENSOR.match(msgtype):
        return None
    what = next(w for k, w in _NOT_SENSOR_WHAT if k in msgtype)
    return f"not a sensor stream: {what}"


def _norm_topic(t: str | None) -> str | None:
    return None if t is None else "/" + t.lstrip("/")


def classify(fielddefs: dict, msgtype: str) -> tuple[list[tuple[str, str]], dict[str, str], list[str]]:
    """(leaf paths, numeric roles -> path, string field paths) of a message type."""
    paths = leaf_paths(fielddefs, msgtype)
    numeric = [(p, t) for p, t in paths if t not in ("string", "wstring") and "[" not in t]
    names = [p for p, _ in numeric]
    roles: dict[str, str] = {}
    for role, i in match_imu(names).items():
        roles[role] = names[i]
    for role, i in match_gps(names).items():
        roles.setdefault(role, names[i])
    strings = [p for p, t in paths if t == "string" and not p.endswith("frame_id")]
    return paths, roles, strings


def _structured(t: Topic, kind: str) -> bool:
    """True when the topic carries the stream's data in message fields, not only in raw
    sentence strings."""
    need = ("acc_x", "gyro_x") if kind == "imu" else ("lat", "lon")
    return all(r in t.roles for r in need)


def _kind(roles: dict[str, str], raw_kinds: dict[str, str]) -> str | None:
    if ("acc_x" in roles and "gyro_x" in roles) or "vnymr" in raw_kinds.values():
        return "imu"
    if "lat" in roles and "lon" in roles or "gga" in raw_kinds.values():
        return "gps"
    if "mag_x" in roles:
        return "mag"
    return None


def _open(path: Path):
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    try:
        if path.suffix == ".bag" and path.is_file():
            reader = Reader1(path)
            reader.open()
            return reader, False
        reader = Reader2(path)
        reader.open()
        return reader, True
    except Exception as err:  # rosbags raises its own error classes per layer
        raise FormatError(
            f"{path}: cannot open the bag ({type(err).__name__}: {err}); "
            "is it a complete ROS 1 .bag, a ROS 2 bag directory, .db3 or .mcap file?"
        ) from err


def _typestore(path: Path, reader, is2: bool, options: ImportOptions):
    """A typestore with every connection's type, from embedded or given definitions."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    base = get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)
    per_conn: list[dict] = []
    missing: list = []
    bad: dict[str, str] = {}
    for c in reader.connections:
        fmt = c.msgdef.format
        if not_sensor_reason(c.msgtype) is not None:
            continue  # never decoded: its definition does not matter
        try:
            typs: dict = {}
            if fmt == MessageDefinitionFormat.MSG and c.msgdef.data:
                typs.update(get_types_from_msg(c.msgdef.data, c.msgtype))
            elif fmt == MessageDefinitionFormat.IDL and c.msgdef.data:
                sep = "=" * 80 + "\n"
                data = c.msgdef.data
                parts = [p.split("\n", 1)[1] for p in data.split(sep)[1:]] if data.startswith(sep) else [data]
                for idl in parts:
                    typs.update(get_types_from_idl(idl))
            elif c.msgtype not in base.fielddefs:
                missing.append(c)
            per_conn.append(typs)
        except Exception as err:  # one bad definition must not stop the other topics
            bad[c.topic] = (f"its embedded definition of {c.msgtype} cannot be parsed "
                            f"({type(err).__name__}: {err})")
            missing.append(c)
    if options.msg_dir:
        per_conn.append(_layouts.types_from_dir(Path(options.msg_dir), [c.msgtype for c in missing]))
    store = get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)
    for typs in per_conn:
        try:
            store.register(typs)
        except Exception as err:  # e.g. two different definitions under one name
            for name in typs:
                for c in reader.connections:
                    if c.msgtype == name and c.topic not in bad:
                        bad[c.topic] = f"its definition of {name} conflicts with another ({err})"
    return store, [c for c in missing if c.msgtype not in store.fielddefs], bad


def _string_kinds(pay, fd: dict, msgtype: str, strings: list[str], cdr: bool,
                  deser) -> dict[str, str]:
    """Which string fields hold raw sentences, from the first few messages: a field whose
    strings mostly start with a ``$VNYMR`` / ``$..GGA`` / ``$..RMC`` sentence (a log line
    that quotes one in its text is not a sentence stream)."""
    if not strings or len(pay) == 0:
        return {}
    k = min(len(pay), 8)
    first = concat_payloads([pay.raw(i) for i in range(k)])
    try:
        cols = decode_bulk(first, fd, msgtype, cdr, want=set(strings).__contains__)
    except BulkUnsupported:  # a layout the bulk decoder cannot walk: rosbags decodes these
        cols = decode_slow([first.raw(i) for i in range(k)], deser, strings)
    out: dict[str, str] = {}
    for p in strings:
        if p not in cols:
            continue
        vals = cols[p].tolist() if isinstance(cols[p], StrColumn) else list(cols[p])
        heads = [v.lstrip("\x00 \r\n")[:7] for v in vals]
        if sum("VNYMR," in h for h in heads) * 2 > len(heads):
            out[p] = "vnymr"
        elif sum(h.startswith("$") and h[3:6] in ("GGA", "RMC") for h in heads) * 2 > len(heads):
            out[p] = "gga"
    return out


def _decode(pay, fd: dict, msgtype: str, cdr: bool, want: set[str], deser) -> tuple[dict, str]:
    try:
        return decode_bulk(pay, fd, msgtype, cdr, want=want.__contains__), "bulk"
    except BulkUnsupported:
        raws = [pay.raw(i) for i in range(len(pay))]
        try:
            return decode_slow(raws, deser, sorted(want)), "rosbags"
        except Exception as err:  # a message rosbags cannot decode: find which ones
            raise LayoutMismatch(f"rosbags: {type(err).__name__}: {err}") from err


def _stamp_candidates(paths: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """(sec, nanosec) field paths of every header stamp, the outermost first."""
    names = {p for p, _ in paths}
    out = []
    for p, _ in paths:
        if p.endswith("stamp.sec"):
            ns = p[: -len("sec")] + "nanosec"
            if ns in names:
                out.append((p, ns))
    return sorted(out, key=lambda x: x[0].count("."))


def _best_header(cols: dict, pairs: list[tuple[str, str]]) -> tuple[np.ndarray | None, str]:
    """The first header stamp that is plausible epoch time (outer header preferred)."""
    from ._streams import _describe_stamps, ns_to_seconds

    first = None
    for sec, nsec in pairs:
        if sec not in cols or nsec not in cols:
            continue
        ns, _ = column_stamp({"stamp_sec": cols[sec], "stamp_nsec": cols[nsec]})
        if first is None:
            first = ns
        if _describe_stamps(ns_to_seconds(ns))[0]:
            if ns is first:
                return ns, ""
            outer = pairs[0][0].rsplit(".stamp.sec", 1)[0]
            inner = sec.rsplit(".stamp.sec", 1)[0]
            return ns, (f"header stamps from {inner} (the outer {outer} stamps are not "
                        "epoch time)")
    return first, ""


def _decode_or_skip(pay: Payloads, recv: np.ndarray, fd: dict, t: Topic, cdr: bool,
                    want: set[str], deser, options: ImportOptions, src: str):
    """(columns, how, payloads, receive stamps, skipped) with undecodable messages dropped.

    A payload that does not follow the layout (cut, corrupt) makes the bulk decode fail
    for all; rosbags then finds which ones fail and the rest are decoded in bulk.
    """
    try:
        cols, how = _decode(pay, fd, t.msgtype, cdr, want, deser)
        return cols, how, pay, recv, {}
    except LayoutMismatch:
        pass
    ok = np.ones(len(pay), dtype=bool)
    for i in range(len(pay)):
        try:
            deser(pay.raw(i))
        except Exception:
            ok[i] = False
    nbad = int(np.count_nonzero(~ok))
    if options.on_error == "raise":
        raise FormatError(f"{src}: topic {t.topic}: message {int(np.argmin(ok))} cannot be "
                          f"decoded as {t.msgtype} ({nbad} such); --on-error skip drops them")
    pay = Payloads(pay.buf, pay.start[ok], pay.length[ok])
    try:
        cols, how = _decode(pay, fd, t.msgtype, cdr, want, deser)
    except LayoutMismatch as err:
        raise FormatError(f"{src}: topic {t.topic}: the messages do not follow the {t.msgtype} "
                          "definition; pass --msg-dir with the right .msg files") from err
    return cols, how, pay, recv[ok], {"undecodable": nbad}


def read_bag(path: Path, options: ImportOptions = DEFAULT_OPTIONS) -> Recording:
    """Read the IMU and GPS streams of one bag (see the module docstring)."""
    src = str(path)
    warnings: list[str] = []
    fast = None
    mcaps = _plain_mcap_files(path)
    try:
        if mcaps:
            fast = _FastMcap(mcaps, warnings)
            reader, is2 = fast, True
        elif path.suffix == ".bag" and path.is_file():
            fast = _FastRos1(path, warnings)
            reader, is2 = fast, False
        elif (fast := _FastDb3.open(_plain_db3_files(path))) is not None:
            reader, is2 = fast, True
        else:
            reader, is2 = _open(path)
    except FormatError as err:
        from ._salvage import open_salvage

        is_mcap = path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap")))
        if not (path.suffix == ".bag" or is_mcap):
            raise
        try:
            reader = open_salvage(path)
        except Exception:
            raise err from None
        if not reader.connections or reader.error is None:
            raise
        is2 = is_mcap
        n = sum(1 for _ in reader.messages())
        warnings.append(
            f"{src}: the bag is damaged or truncated ({reader.error}); its {n} messages "
            "before the damage were read"
        )
    try:
        store, missing, bad_defs = _typestore(path, reader, is2, options)
        fd = store.fielddefs
        topics: dict[str, Topic] = {}
        for c in reader.connections:
            t = topics.setdefault(c.topic, Topic(topic=c.topic, msgtype=c.msgtype))
            t.conns.append(c)
        # the raw payloads of every topic, in one pass
        payloads: dict[str, Payloads] = {}
        stamps: dict[str, np.ndarray] = {}
        # the fast scan reads the files as they are: not for bags whose messages or files
        # rosbags must decompress first (rosbag2 'message' / 'file' compression)
        db3 = _plain_db3_files(path) if is2 and fast is None and not hasattr(reader, "error") else []
        if fast is not None:
            for t in topics:
                payloads[t], stamps[t] = fast.payloads[t]
        got = _read_db3(db3) if db3 else None
        expected = sum(int(getattr(c, "msgcount", 0) or 0) for c in reader.connections)
        if got is not None and sum(len(p) for p, _ in got.values()) != expected:
            got = None  # not what rosbags sees: let rosbags read it
        if fast is not None:
            for t in topics:
                payloads[t], stamps[t] = fast.payloads[t]
        elif got is not None:
            empty = (concat_payloads([]), np.zeros(0, np.int64))
            for t in topics:
                payloads[t], stamps[t] = got.get(t, empty)
        else:
            raws: dict[str, list] = {t: [] for t in topics}
            times: dict[str, list] = {t: [] for t in topics}
            try:
                for conn, ts, raw in reader.messages():
                    raws[conn.topic].append(raw)
                    times[conn.topic].append(ts)
            except Exception as err:
                warnings.append(
                    f"{src}: the bag is damaged after {sum(map(len, raws.values()))} messages "
                    f"({type(err).__name__}: {err}); everything before the damage was read"
                )
            for t in topics:
                payloads[t] = concat_payloads(raws[t])
                stamps[t] = np.asarray(times[t], dtype=np.int64)
            del raws, times
    finally:
        reader.close()

    unknown = []
    for t in topics.values():
        why = not_sensor_reason(t.msgtype)
        if why is not None:
            t.use, t.reason = "skipped", why
            continue
        if t.msgtype not in fd or t.topic in bad_defs:
            t.kind = None
            unknown.append(t)
            continue
        t.paths, t.roles, t.strings = classify(fd, t.msgtype)
    # types without definitions: try --msg-dir and the common layouts on the payloads
    for t in unknown:
        pay = payloads[t.topic]
        found = _layouts.guess_layout(pay, t.msgtype, is2)
        if found is None and t.topic not in bad_defs:
            found = _layouts.infer_gps_layout(pay, t.msgtype, is2, stamps[t.topic])
        if found is None:
            t.use = "skipped"
            name = t.msgtype.rsplit("/", 1)[-1]
            t.reason = (f"{bad_defs.get(t.topic, 'no definition in the bag')}, no known layout "
                        "decodes every byte of it and no GPS fields could be inferred; pass "
                        f"--msg-dir with a folder holding {name}.msg (the definition of "
                        f"{t.msgtype})")
            if len(pay):
                warnings.append(f"{src}: topic {t.topic} ({t.msgtype}): {t.reason}")
            continue
        fd = {**fd, **found[0]}
        warnings.append(f"{src}: {t.topic}: {found[1]}")
        t.paths, t.roles, t.strings = classify(fd, t.msgtype)

    imu_t = _norm_topic(options.imu_topic)
    gps_t = _norm_topic(options.gps_topic)
    deser_fn = store.deserialize_cdr if is2 else store.deserialize_ros1
    for t in topics.values():
        if not t.paths:
            continue
        pay = payloads[t.topic]
        try:
            rk = _string_kinds(pay, fd, t.msgtype, t.strings, is2,
                               lambda b, m=t.msgtype: deser_fn(b, m))
        except Exception as err:  # its first messages do not decode: not a usable stream
            t.use, t.reason = "skipped", (f"its first messages do not decode as {t.msgtype} "
                                          f"({type(err).__name__}: {err})")
            continue
        for p, k in rk.items():
            t.roles.setdefault(k, p)
        t.kind = _kind(t.roles, rk)
    by_norm = {_norm_topic(k): k for k in topics}
    for want_t, opt in ((imu_t, "--imu-topic"), (gps_t, "--gps-topic")):
        if want_t is not None and want_t not in by_norm:
            raise StreamNotFoundError(
                f"{src}: {opt} {want_t} is not in the bag; topics: " + _topic_list(topics)
            )

    def pick(kind: str, forced: str | None) -> Topic | None:
        if forced is not None:
            return topics[by_norm[forced]]
        cands = [t for t in topics.values() if t.kind == kind and len(payloads[t.topic])]
        if not cands:
            return None
        # prefer structured fields over raw strings of the same data (a recorder writes
        # both: the strings then only fill what the fields lack), then the richest (IMU
        # with its magnetometer), then the busiest
        cands.sort(key=lambda t: (-_structured(t, kind), -("mag_x" in t.roles or "vnymr" in t.roles),
                                  -len(payloads[t.topic])))
        if sum(_structured(c, kind) == _structured(cands[0], kind) for c in cands) > 1:
            warnings.append(
                f"{src}: several {kind.upper()} topics ({', '.join(c.topic for c in cands)}); "
                f"using {cands[0].topic} (choose with --{kind}-topic)"
            )
        return cands[0]

    imu_topic = pick("imu", imu_t)
    gps_topic = pick("gps", gps_t)
    if imu_topic is None and gps_topic is None:
        if unknown and not options.msg_dir:
            raise FormatError(
                f"{src}: no IMU or GPS stream found; types without definitions: "
                + ", ".join(f"{t.topic} ({t.msgtype})" for t in unknown)
                + "; pass --msg-dir with a folder holding "
                + ", ".join(sorted({t.msgtype.rsplit('/', 1)[-1] + '.msg' for t in unknown}))
            )
        raise StreamNotFoundError(
            f"{src}: no IMU or GPS stream found; topics: {_topic_list(topics)}"
        )
    streams, imu, gps = [], None, None
    if imu_topic is not None:
        t = imu_topic
        t.use = "imu"
        want = {p for r, p in t.roles.items() if r not in ("gga",)}
        stamp_pairs = _stamp_candidates(t.paths)
        want |= {p for pair in stamp_pairs for p in pair}
        cols_by_path, how, pay, recv, bad = _decode_or_skip(
            payloads[t.topic], stamps[t.topic], fd, t, is2, want,
            lambda b, m=t.msgtype: deser_fn(b, m), options, src)
        cols = {r: cols_by_path[p] for r, p in t.roles.items() if p in cols_by_path and r not in ("vnymr", "gga")}
        n = len(pay)
        vn = cols_by_path.get(t.roles["vnymr"]) if "vnymr" in t.roles else None
        if isinstance(vn, StrColumn):
            vn = _LazyStrings(vn)
        raw = imu_from_columns(cols, n, source=src, topic=t.topic, msgtype=t.msgtype,
                               vnymr=vn, on_error=options.on_error)
        raw.inferences.insert(0, f"IMU stream {t.topic} ({t.msgtype}) found by structure"
                                 f"{_others(topics, t, payloads)}; decoded with {how}")
        hdr, why = _best_header(cols_by_path, stamp_pairs)
        if why:
            raw.inferences.append(why)
        raw.header_ns = hdr
        raw.receive_ns = recv
        raw.skipped.update(bad)  # reported with the stream's other skipped records
        # a separate magnetometer topic: pair by time
        if not np.isfinite(raw.mag).any():
            mags = [m for m in topics.values() if m.kind == "mag" and len(payloads[m.topic])]
            if mags:
                raw = _pair_mag(raw, mags[0], payloads[mags[0].topic], stamps[mags[0].topic],
                                fd, is2, options, deser_fn, src)
        if _absent_ypr(raw.ypr) or not np.isfinite(raw.mag).any():
            raw = _fill_from_strings(raw, t, "vnymr", topics, payloads, stamps, fd, is2,
                                     deser_fn, options, src)
        imu, info, w = build_imu(raw, options)
        streams.append(info)
        warnings.extend(w)
    if gps_topic is not None:
        t = gps_topic
        t.use = "gps"
        want = set(t.roles.values())
        # a UTM band letter (text): evidence on the latitude's hemisphere
        band_path = next((p for p in t.strings
                          if re.search(r"(^|[._])(utm_)?(letter|band|zone_letter)$", p.lower())), None)
        if band_path:
            want.add(band_path)
        cols_by_path, how, pay, recv, bad = _decode_or_skip(
            payloads[t.topic], stamps[t.topic], fd, t, is2, want,
            lambda b, m=t.msgtype: deser_fn(b, m), options, src)
        cols = {r: cols_by_path[p] for r, p in t.roles.items() if p in cols_by_path and r != "gga"}
        if "fix_quality" in t.roles and t.roles["fix_quality"].endswith("status.status"):
            # NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS -> GGA-like 0, 1, 2, 2
            st = np.asarray(cols["fix_quality"], dtype=float)
            cols["fix_quality"] = np.clip(st + 1, 0, 2)
        n = len(pay)
        gga = cols_by_path.get(t.roles["gga"]) if "gga" in t.roles else None
        if isinstance(gga, StrColumn):
            gga = gga.tolist()
        raw = gps_from_columns(cols, n, source=src, topic=t.topic, msgtype=t.msgtype, gga=gga)
        band = cols_by_path.get(band_path) if band_path else None
        if isinstance(band, StrColumn):
            raw.utm_band_stated = band.tolist(np.arange(min(len(band), 50)))
        raw.inferences.insert(0, f"GPS stream {t.topic} ({t.msgtype}) found by structure"
                                 f"{_others(topics, t, payloads)}")
        hdr, _ = column_stamp(cols)
        raw.header_ns = hdr
        raw.receive_ns = recv
        raw.skipped.update(bad)  # reported with the stream's other skipped records
        if raw.speed_mps is None or not np.isfinite(raw.speed_mps).any():
            raw = _fill_from_velocity(raw, topics, payloads, stamps, fd, is2, deser_fn,
                                      options, src)
        if "gga" not in t.roles:
            raw = _fill_from_strings(raw, t, "gga", topics, payloads, stamps, fd, is2,
                                     deser_fn, options, src)
        gps, info, w = build_gps(raw, options)
        streams.append(info)
        warnings.extend(w)
    return Recording(imu=imu, gps=gps, streams=tuple(streams), warnings=tuple(warnings),
                     sources=(src,), topics=_topic_infos(src, topics, payloads))


def _topic_infos(src: str, topics: dict[str, Topic], payloads: dict[str, Payloads]) -> tuple:
    """What was done with every topic (:class:`imunav.model.TopicInfo`)."""
    from ..model import TopicInfo

    out = []
    for t in topics.values():
        use, reason = t.use, t.reason
        if not use:
            if t.kind in ("imu", "gps") and not _structured(t, t.kind):
                use, reason = "unused", ("raw sentences of the device: the chosen topic's "
                                         "fields carry what they hold")
            elif t.kind in ("imu", "gps", "mag"):
                use, reason = "unused", f"another {t.kind.upper()} topic was chosen"
            elif not len(payloads[t.topic]):
                use, reason = "skipped", "no messages"
            else:
                use, reason = "skipped", "not a sensor stream: no IMU, magnetometer, GPS or raw sentence fields"
        out.append(TopicInfo(source=src, topic=t.topic, msgtype=t.msgtype,
                             count=len(payloads[t.topic]), use=use, reason=reason))
    return tuple(out)


def _plain_mcap_files(path: Path) -> list[Path]:
    """The MCAP files of a bag that can be scanned as they are (no rosbag2 compression)."""
    if path.is_file():
        return [path] if path.suffix == ".mcap" else []
    files = sorted(path.glob("*.mcap"))
    if not files or any(path.glob("*.db3")):
        return []
    meta = path / "metadata.yaml"
    if meta.exists():
        m = re.search(r"compression_mode:\s*['\"]?(\w*)", meta.read_text(errors="replace"))
        if m and m.group(1).lower() not in ("", "none"):
            return []
    return files


def _plain_db3_files(path: Path) -> list[Path]:
    """The sqlite3 files of a ROS 2 bag whose messages are stored uncompressed."""
    if path.is_file():
        return [path] if path.suffix == ".db3" else []
    meta = path / "metadata.yaml"
    if meta.exists():
        m = re.search(r"compression_mode:\s*['\"]?(\w*)", meta.read_text(errors="replace"))
        if m and m.group(1).lower() not in ("", "none"):
            return []
    return sorted(path.glob("*.db3"))


class _FastRos1:
    """The connections and payloads of a ROS 1 bag, read by :mod:`._ros1fast`."""

    def __init__(self, path: Path, warnings: list[str]) -> None:
        from ._ros1fast import read_ros1_payloads

        try:
            got, conns, damage = read_ros1_payloads(path)
        except Exception as err:
            raise FormatError(f"{path}: cannot read the ROS 1 bag ({err}); is it a .bag file "
                              "(format 2.0)?") from err
        if not conns:
            raise FormatError(f"{path}: no connection records in the bag (empty, or damaged "
                              "before the first message)")
        if damage:
            n = sum(len(p) for p, _ in got.values())
            warnings.append(f"{path}: the bag is damaged or truncated ({damage}); its {n} "
                            "messages before the damage were read")
        self.connections = conns
        empty = (concat_payloads([]), np.zeros(0, np.int64))
        self.payloads = {c.topic: got.get(c.topic, empty) for c in conns}

    def close(self) -> None:
        pass


class _FastDb3:
    """The connections and payloads of plain sqlite3 bag files, read by :mod:`._db3fast`
    (None from :meth:`open` when a file needs the sqlite3 module)."""

    def __init__(self, connections: list, payloads: dict[str, tuple[Payloads, np.ndarray]]) -> None:
        self.connections = connections
        self.payloads = payloads

    @classmethod
    def open(cls, files: list[Path]) -> _FastDb3 | None:
        if not files:
            return None
        from rosbags.interfaces import MessageDefinitionFormat

        from ._db3fast import read_db3_payloads
        from ._salvage import _Conn, _MsgDef

        fmts = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
        conns: list = []
        parts: dict[str, list] = {}
        for f in files:
            got = read_db3_payloads(f)
            if got is None:
                return None
            pays, topics = got
            for t in topics:
                if t.name not in parts:
                    fmt = fmts.get(t.encoding, MessageDefinitionFormat.NONE)
                    conns.append(_Conn(t.id, t.name, t.msgtype, _MsgDef(fmt, t.msgdef)))
                parts.setdefault(t.name, []).append(pays[t.name])
        if not conns:
            return None
        return cls(conns, {t: _merge(lst) for t, lst in parts.items()})

    def close(self) -> None:
        pass


class _FastMcap:
    """The connections and payloads of plain MCAP files, read by :mod:`._mcapfast`."""

    def __init__(self, files: list[Path], warnings: list[str]) -> None:
        from rosbags.interfaces import MessageDefinitionFormat

        from ._mcapfast import read_mcap_payloads
        from ._salvage import _Conn, _MsgDef

        fmts = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
        self.connections: list = []
        parts: dict[str, list] = {}
        for f in files:
            try:
                chans, damage = read_mcap_payloads(f)
            except Exception as err:
                raise FormatError(
                    f"{f}: cannot read the MCAP file ({err}); is it a complete .mcap file?"
                ) from err
            if damage:
                n = sum(len(c.payloads) for c in chans.values())
                warnings.append(f"{f}: the file is damaged or truncated ({damage}); its {n} "
                                "messages before the damage were read")
            for cid, c in chans.items():
                if c.topic not in parts:
                    fmt = fmts.get(c.schema_encoding, MessageDefinitionFormat.NONE)
                    self.connections.append(_Conn(cid, c.topic, c.schema_name or "unknown/msg/Unknown",
                                                  _MsgDef(fmt, c.schema_data)))
                parts.setdefault(c.topic, []).append((c.payloads, c.log_time_ns))
        if not self.connections:
            raise FormatError(f"{files[0]}: no channels in the MCAP file (empty or not a bag)")
        self.payloads = {t: _merge(lst) for t, lst in parts.items()}

    def close(self) -> None:
        pass


def _merge(parts: list[tuple[Payloads, np.ndarray]]) -> tuple[Payloads, np.ndarray]:
    """One Payloads (sorted by time) from several files' payloads of one topic."""
    if not parts:
        return concat_payloads([]), np.zeros(0, np.int64)
    if len(parts) == 1:
        return parts[0]
    bufs, starts, lens, times = [], [], [], []
    off = 0
    for pay, t in parts:
        bufs.append(pay.buf)
        starts.append(pay.start + off)
        lens.append(pay.length)
        times.append(t)
        off += pay.buf.size
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    return Payloads(np.concatenate(bufs), np.concatenate(starts)[order],
                    np.concatenate(lens)[order]), t[order]


class _LazyStrings:
    """A sequence view of a :class:`StrColumn` (decodes on slicing / listing)."""

    def __init__(self, col: StrColumn) -> None:
        self.col = col

    def __len__(self) -> int:
        return len(self.col)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return self.col.tolist(np.arange(len(self.col))[i])
        return self.col.get(i)

    def __iter__(self):
        return iter(self.col.lines())


def _pair_mag(raw, mag_t: Topic, pay, recv: list, fd: dict, is2: bool, options: ImportOptions,
              deser, src: str):
    want = {p for r, p in mag_t.roles.items() if r.startswith("mag_") or r.startswith("stamp")}
    try:
        cols_by_path, _, _, recv, _ = _decode_or_skip(
            pay, np.asarray(recv, dtype=np.int64), fd, mag_t, is2, want,
            lambda b, m=mag_t.msgtype: deser(b, m), options, src)
    except FormatError as err:
        mag_t.use, mag_t.reason = "skipped", f"its messages do not decode ({err})"
        return raw  # the IMU stands without its magnetometer
    mag_t.use, mag_t.reason = "magnetometer", f"paired by time with {raw.topic}"
    cols = {r: cols_by_path[p] for r, p in mag_t.roles.items() if p in cols_by_path}
    mag = np.column_stack([np.asarray(cols[f"mag_{a}"], float) for a in "xyz"])
    hdr, _ = column_stamp(cols)
    from ._streams import choose_clock

    t_mag, _, _ = choose_clock(hdr, np.asarray(recv, dtype=np.int64), options.clock)
    t_imu, _, _ = choose_clock(raw.header_ns, raw.receive_ns, options.clock)
    dt = np.median(np.diff(np.sort(t_imu))) if t_imu.size > 1 else 0.05
    paired, k = pair_by_time(t_imu, t_mag, mag, tol_s=max(float(dt), 1e-3))
    raw.mag = paired
    raw.inferences.append(
        f"magnetometer from the separate topic {mag_t.topic} ({mag_t.msgtype}), paired by "
        f"time with the nearest sample within one IMU period: {k} of {t_imu.size} paired"
    )
    return raw


def _fill_from_velocity(raw, topics: dict[str, Topic], payloads: dict, stamps: dict, fd: dict,
                        is2: bool, deser, options: ImportOptions, src: str):
    """``raw`` GPS with speed and course over ground from a velocity topic
    (``geometry_msgs/TwistStamped``, ENU: x east, y north, as ``imunav record`` writes
    ``/gps/vel``), paired by time with the nearest within half a fix period."""
    from ._streams import choose_clock

    cands = [o for o in topics.values() if len(payloads[o.topic])
             and {"twist.linear.x", "twist.linear.y"} <= {p for p, _ in o.paths}]
    if not cands:
        return raw
    o = max(cands, key=lambda c: len(payloads[c.topic]))
    want = {"twist.linear.x", "twist.linear.y"} | {p for r, p in o.roles.items() if r.startswith("stamp")}
    try:
        cols_by_path, _, _, recv, _ = _decode_or_skip(
            payloads[o.topic], stamps[o.topic], fd, o, is2, want,
            lambda b, m=o.msgtype: deser(b, m), options, src)
    except FormatError:
        return raw  # a complement: the fixes stand without it
    o.use, o.reason = "complement", f"speed and course over ground for {raw.topic}"
    cols = {r: cols_by_path[p] for r, p in o.roles.items() if p in cols_by_path}
    hdr, _ = column_stamp(cols)
    t_vel, _, _ = choose_clock(hdr, np.asarray(recv, dtype=np.int64), options.clock)
    t_own, _, _ = choose_clock(raw.header_ns, raw.receive_ns, options.clock)
    period = float(np.median(np.diff(np.sort(t_own)))) if t_own.size > 1 else 1.0
    tol = max(0.5 * period, 1e-3)
    ve = np.asarray(cols_by_path["twist.linear.x"], float)
    vn = np.asarray(cols_by_path["twist.linear.y"], float)
    v = np.column_stack([np.hypot(ve, vn), np.mod(np.arctan2(ve, vn), 2.0 * np.pi)])
    got, k = pair_by_time(t_own, t_vel, v, tol)
    raw.speed_mps, raw.course_rad = got[:, 0], got[:, 1]
    raw.inferences.append(
        f"speed and course over ground from {o.topic} ({o.msgtype}, ENU: x east, y north), "
        f"paired by time within {tol:.3g} s: {k} of {t_own.size} fixes")
    return raw


def _absent_ypr(ypr: np.ndarray | None) -> bool:
    return ypr is None or not np.isfinite(ypr).any()


def _fill_from_strings(raw, chosen: Topic, role: str, topics: dict[str, Topic],
                       payloads: dict, stamps: dict, fd: dict, is2: bool, deser,
                       options: ImportOptions, src: str):
    """``raw`` (from a structured topic) with what its fields lack filled from a topic of
    raw sentence strings of the same device (``role`` 'vnymr': yaw/pitch/roll and the
    magnetometer; 'gga': HDOP, satellites, speed and course from GGA + RMC), paired by
    time with the nearest string within half a period. The strings are not used for
    what the fields carry."""
    from ._streams import choose_clock

    cands = [o for o in topics.values() if o is not chosen and role in o.roles
             and len(payloads[o.topic])]
    if not cands:
        return raw
    o = max(cands, key=lambda c: len(payloads[c.topic]))
    try:
        cols_by_path, _, _, recv, _ = _decode_or_skip(
            payloads[o.topic], stamps[o.topic], fd, o, is2, {o.roles[role]},
            lambda b, m=o.msgtype: deser(b, m), options, src)
    except FormatError:
        return raw  # the strings are a complement: the structured stream stands alone
    lines = cols_by_path.get(o.roles[role])
    if lines is None:
        return raw
    lines = lines.tolist() if isinstance(lines, StrColumn) else list(lines)
    t_own, _, _ = choose_clock(raw.header_ns, raw.receive_ns, options.clock)
    t_str, _, _ = choose_clock(None, np.asarray(recv, dtype=np.int64), "auto")
    period = float(np.median(np.diff(np.sort(t_own)))) if t_own.size > 1 else 1.0
    tol = max(0.5 * period, 1e-3)
    filled: list[str] = []
    if role == "vnymr":
        from ..protocol import vn100

        blk = vn100.parse_vnymr_block(lines, on_error="skip", source=src)
        ok = blk.ok
        ts = t_str[ok]
        if _absent_ypr(raw.ypr):
            raw.ypr, _ = pair_by_time(t_own, ts, blk.ypr[ok], tol)
            raw.ypr_units, raw.ypr_recorded_units = "rad", "deg"
            raw.ypr_units_source = f"the raw $VNYMR strings on {o.topic}"
            filled.append("yaw/pitch/roll")
        if not np.isfinite(raw.mag).any():
            raw.mag, _ = pair_by_time(t_own, ts, blk.mag[ok], tol)
            raw.mag_units, raw.mag_recorded_units = "tesla", "gauss"
            raw.mag_units_source = f"the raw $VNYMR strings on {o.topic}"
            filled.append("magnetometer")
        n_ok = int(np.count_nonzero(ok))
    else:
        from ._assemble import parse_gga_lines

        g = parse_gga_lines(lines)
        if g is None:
            return raw
        keep = ~g["merged"] & np.isfinite(g["utc_s"])
        ts = t_str[keep]
        for name, key, attr in (("HDOP", "hdop", "hdop"), ("satellites", "num_sats", "num_sats"),
                                ("speed", "speed", "speed_mps"), ("course", "course", "course_rad")):
            cur = getattr(raw, attr)
            if cur is not None and np.isfinite(np.asarray(cur, float)).any() and not (
                    key == "num_sats" and np.all(np.asarray(cur) < 0)):
                continue
            vals = g[key][keep]
            if not np.isfinite(vals).any():
                continue
            got, _ = pair_by_time(t_own, ts, vals[:, None], tol)
            got = got[:, 0]
            setattr(raw, attr, np.nan_to_num(got, nan=-1).astype(np.int16)
                    if key == "num_sats" else got)
            filled.append(name)
        n_ok = int(np.count_nonzero(keep))
    if filled:
        o.use, o.reason = "complement", f"{', '.join(filled)} for {chosen.topic}"
        raw.inferences.append(
            f"{', '.join(filled)} from the raw strings on {o.topic} ({n_ok} valid), paired by "
            f"time within {tol:.3g} s (the fields of {chosen.topic} lack them)")
    return raw


def _others(topics: dict[str, Topic], chosen: Topic, payloads: dict[str, Payloads]) -> str:
    rest = [t for t in topics.values() if t is not chosen]
    if not rest:
        return ""
    shown = ", ".join(f"{t.topic} ({t.msgtype}, {len(payloads[t.topic])} msgs)" for t in rest[:8])
    more = f" and {len(rest) - 8} more" if len(rest) > 8 else ""
    return f" (other topics: {shown}{more})"


def _topic_list(topics: dict[str, Topic]) -> str:
    return ", ".join(f"{t.topic} ({t.msgtype})" for t in topics.values()) or "none"

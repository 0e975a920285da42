"""Sequential readers for damaged bags: everything up to the damage, then stop.

rosbags opens a bag through its index (ROS 1: at the end; MCAP: the summary section),
so a truncated recording (the laptop died, the copy stopped) does not open at all.
These readers walk the records from the start instead and stop at the first record
that cannot be read, reporting where. They expose the small part of the rosbags reader
interface that :mod:`._bag` uses: ``connections`` and ``messages()``.
"""

from __future__ import annotations

import struct
from pathlib import Path

from ._connection import _Conn, _MsgDef
from ._ros1fast import decompress_chunk

__all__ = ["SalvageReader", "open_salvage"]


class SalvageReader:
    """Connections and (conn, log time ns, raw payload) messages read up to the damage."""

    def __init__(self, conns: dict[int, _Conn], msgs: list, error: str | None) -> None:
        self._conns = conns
        self._msgs = msgs
        self.error = error
        """Why reading stopped early (None if the file ended cleanly)."""

    @property
    def connections(self) -> list[_Conn]:
        return list(self._conns.values())

    def messages(self):
        for cid, t, raw in self._msgs:
            yield self._conns[cid], t, raw

    def close(self) -> None:
        pass


def _ros1_fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    i = 0
    while i + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, i)
        i += 4
        item = header[i : i + n]
        i += n
        k, _, v = item.partition(b"=")
        out[k.decode("latin-1")] = v
    return out


def _salvage_ros1(data: bytes) -> SalvageReader:
    from rosbags.interfaces import MessageDefinitionFormat

    conns: dict[int, _Conn] = {}
    msgs: list = []
    error = None

    def walk(buf: bytes, pos: int, top: bool) -> str | None:
        end = len(buf)
        while pos < end:
            if pos + 4 > end:
                return f"record header cut at byte {pos}"
            (hl,) = struct.unpack_from("<I", buf, pos)
            if pos + 4 + hl + 4 > end:
                return f"record cut at byte {pos}"
            hdr = _ros1_fields(buf[pos + 4 : pos + 4 + hl])
            (dl,) = struct.unpack_from("<I", buf, pos + 4 + hl)
            d0 = pos + 8 + hl
            if d0 + dl > end:
                if top and hdr.get("op", b"")[:1] == b"\x05" and hdr.get("compression", b"none") == b"none":
                    walk(buf[d0:end], 0, False)  # an uncompressed chunk: its whole records
                    return f"the chunk at byte {pos} is cut after {end - d0} of {dl} bytes"
                return f"record data cut at byte {pos}"
            body = buf[d0 : d0 + dl]
            op = hdr.get("op", b"\x00")[:1]
            if op == b"\x07":  # connection
                cid = struct.unpack("<I", hdr["conn"])[0]
                ch = _ros1_fields(body)
                conns[cid] = _Conn(cid, hdr["topic"].decode(), _ros1_type(ch["type"].decode()),
                                   _MsgDef(MessageDefinitionFormat.MSG,
                                           ch.get("message_definition", b"").decode()))
            elif op == b"\x02":  # message data
                cid = struct.unpack("<I", hdr["conn"])[0]
                sec, nsec = struct.unpack("<II", hdr["time"])
                if cid in conns:
                    msgs.append((cid, sec * 1_000_000_000 + nsec, body))
            elif op == b"\x05" and top:  # chunk
                comp = hdr.get("compression", b"none").decode()
                try:  # another compression name: read as uncompressed
                    inner = decompress_chunk(body, comp) if comp in ("bz2", "lz4") else body
                except Exception as err:
                    return f"chunk at byte {pos} cannot be decompressed ({err})"
                why = walk(inner, 0, False)
                if why:
                    return f"inside the chunk at byte {pos}: {why}"
            pos = d0 + dl
        return None

    magic = b"#ROSBAG V2.0\n"
    if not data.startswith(magic):
        return SalvageReader({}, [], "not a ROS 1 bag")
    error = walk(data, len(magic), True)
    return SalvageReader(conns, msgs, error)


def _ros1_type(t: str) -> str:
    return t if "/msg/" in t else t.replace("/", "/msg/", 1)


def _salvage_mcap(path: Path) -> SalvageReader:
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from rosbags.interfaces import MessageDefinitionFormat

    schemas: dict[int, Schema] = {}
    conns: dict[int, _Conn] = {}
    msgs: list = []
    error = None

    def handle(rec) -> None:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            sc = schemas.get(rec.schema_id)
            fmt = MessageDefinitionFormat.MSG if sc is not None and sc.encoding == "ros2msg" else (
                MessageDefinitionFormat.IDL if sc is not None and sc.encoding == "ros2idl"
                else MessageDefinitionFormat.NONE)
            conns[rec.id] = _Conn(rec.id, rec.topic, sc.name if sc else "unknown/msg/Unknown",
                                  _MsgDef(fmt, sc.data.decode() if sc else ""))
        elif isinstance(rec, Message) and rec.channel_id in conns:
            msgs.append((rec.channel_id, rec.log_time, rec.data))

    with path.open("rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, validate_crcs=False).records:
                if isinstance(rec, Chunk):
                    for inner in breakup_chunk(rec, validate_crc=False):
                        handle(inner)
                else:
                    handle(rec)
        except Exception as err:  # the damage: stop here, keep what was read
            error = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    return SalvageReader(conns, msgs, error)


def open_salvage(path: Path) -> SalvageReader:
    """A sequential reader of a damaged ``.bag`` or ``.mcap`` file (or bag folder)."""
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            return SalvageReader({}, [], "no .mcap file to salvage")
        path = files[0]
    if path.suffix == ".mcap":
        return _salvage_mcap(path)
    return _salvage_ros1(path.read_bytes())

"""Raw message payloads of ROS 1 bags without a Python object per message.

A ROS 1 bag (format 2.0) is a sequence of records ``u32 header_len, header fields
(u32 len, name=value), u32 data_len, data``; chunk records hold connection and
message-data records, optionally bz2/lz4 compressed. One compiled walk per file or
decompressed chunk (:func:`~._scankernels.walk_ros1`) locates every message-data record,
whatever the messages' sizes and the connections' interleaving; the few connection and
chunk records are read here. The payloads stay in
the file's bytes (or the decompressed chunks): :class:`~._bulk.Payloads` point into them.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ._bulk import Payloads, grouped_messages, scan_chunks, scan_file
from ._scankernels import WALK_CUT, WALK_CUT_HEADER, Walk, walk_ros1

__all__ = ["read_ros1_payloads"]

MAGIC = b"#ROSBAG V2.0\n"


def _fields(raw: bytes, start: int, end: int) -> dict[str, tuple[int, int]]:
    """name -> (value offset, value length) of a record header in raw[start:end]."""
    out: dict[str, tuple[int, int]] = {}
    i = start
    while i + 4 <= end:
        (n,) = struct.unpack_from("<I", raw, i)
        i += 4
        eq = raw.find(b"=", i, i + n)
        if eq < 0:
            break
        out[raw[i:eq].decode("latin-1")] = (eq + 1, i + n - eq - 1)
        i += n
    return out


class _Scanner:
    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.types: dict[int, tuple[str, str]] = {}
        """conn id -> (ROS 1 type name, message definition)."""
        self.bufs: list[np.ndarray] = []
        self.parts: list[tuple[int, Walk]] = []
        """(buffer number, the messages a walk found in it)."""
        self.error: str | None = None

    def records(self, raw: bytes, arr: np.ndarray, start: int, end: int, top: bool, bi: int) -> None:
        """The records in ``arr[start:end]``: the message data records located by one
        compiled walk (:func:`~._scankernels.walk_ros1`), the connection and chunk
        records it lists read here."""
        w = walk_ros1(arr, start, end)
        self.parts.append((bi, w))
        unpack = struct.unpack_from
        recs = list(zip(w.op.tolist(), w.pos.tolist(), w.length.tolist(), strict=True))
        cut = recs.pop() if w.status == WALK_CUT else None
        chunks = []
        for op, p, dl in recs:
            (hl,) = unpack("<I", raw, p)
            f = _fields(raw, p + 4, p + 4 + hl)
            d0 = p + 8 + hl
            if op == 0x07 and "conn" in f and "topic" in f:
                cid = unpack("<I", raw, f["conn"][0])[0]
                if cid not in self.topics:
                    self.topics[cid] = _value(raw, f, "topic")
                    ch = _fields(raw, d0, d0 + dl)
                    self.types[cid] = (_value(raw, ch, "type"), _value(raw, ch, "message_definition"))
            elif op == 0x05 and top:
                comp = _value(raw, f, "compression")
                chunks.append((p, d0, d0 + dl,
                               None if comp in ("none", "") else decompress_chunk, (comp,)))
        bad = scan_chunks(self, raw, arr, bi, chunks) if chunks else None
        if bad is not None:  # nothing after the damage: drop the later top-level messages
            self.parts[self.parts.index((bi, w))] = (bi, w.head(int(np.count_nonzero(w.q < bad))))
            return
        p = w.stop
        if cut is not None:
            op, p, dl = cut
            (hl,) = unpack("<I", raw, p)
            f = _fields(raw, p + 4, p + 4 + hl)
            d0 = p + 8 + hl
            if top and op == 0x05 and _value(raw, f, "compression") in ("none", ""):
                self.records(raw, arr, d0, end, False, bi)  # the whole records of a cut chunk
                self.error = f"the chunk at byte {p} is cut after {end - d0} of {dl} bytes"
            else:
                self.error = f"the record at byte {p} is cut"
        elif w.status == WALK_CUT_HEADER:
            self.error = (f"a record at byte {p} is cut" if p + 4 > end
                          else f"the record header at byte {p} is cut")


def decompress_chunk(body: bytes, comp: str) -> bytes:
    """The records of a ROS 1 chunk: ``none`` / empty as they are, ``bz2`` or ``lz4``."""
    if comp in ("none", ""):
        return body
    if comp == "bz2":
        import bz2

        return bz2.decompress(body)
    if comp == "lz4":
        import lz4.frame

        return lz4.frame.decompress(body)
    raise ValueError(f"unknown compression {comp!r}")


def _value(raw: bytes, f: dict[str, tuple[int, int]], name: str) -> str:
    if name not in f:
        return ""
    o, n = f[name]
    return raw[o : o + n].decode("utf-8", "replace")


def read_ros1_payloads(path: Path) -> tuple[dict[str, tuple[Payloads, np.ndarray]], list, str | None]:
    """(topic -> (payloads, receive time ns) sorted by time, connections, damage or None).

    Connections are ``_Conn(id, topic, msgtype, msgdef)`` with the ROS 2 style type name
    (``pkg/msg/Name``) and the embedded definition, one per topic.
    """
    sc = scan_file(path, MAGIC, _Scanner(), "not a ROS 1 bag (no '#ROSBAG V2.0' header)")
    out = grouped_messages(sc.bufs, sc.parts, sc.topics)
    from rosbags.interfaces import MessageDefinitionFormat

    from ._connection import _Conn, _MsgDef

    conns = []
    seen: set[str] = set()
    for cid, topic in sc.topics.items():
        if topic in seen:
            continue
        seen.add(topic)
        typ, msgdef = sc.types.get(cid, ("", ""))
        name = typ if "/msg/" in typ else typ.replace("/", "/msg/", 1)
        conns.append(_Conn(cid, topic, name, _MsgDef(MessageDefinitionFormat.MSG, msgdef)))
    return out, conns, sc.error

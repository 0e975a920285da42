"""Raw message payloads of ROS 1 bags without a Python object per message.

A ROS 1 bag (format 2.0) is a sequence of records ``u32 header_len, header fields
(u32 len, name=value), u32 data_len, data``; chunk records hold connection and
message-data records, optionally bz2/lz4 compressed. Runs of message-data records with
the same header layout and length (fixed-size messages) are located with one vectorised
probe; everything else is stepped through one record at a time. The payloads stay in
the file's bytes (or the decompressed chunks): :class:`~._bulk.Payloads` point into them.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ._bulk import Payloads, join_buffers, scan_chunk, scan_file, time_sorted_payloads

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


def _u32(a: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return a[pos[:, None] + np.arange(4)].view("<u4")[:, 0].astype(np.int64)


class _Scanner:
    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.types: dict[int, tuple[str, str]] = {}
        """conn id -> (ROS 1 type name, message definition)."""
        self.bufs: list[np.ndarray] = []
        self.parts: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.error: str | None = None

    def records(self, raw: bytes, arr: np.ndarray, start: int, end: int, top: bool, bi: int) -> None:
        p = start
        probe = 64
        slow = 0
        unpack = struct.unpack_from
        while p < end:
            if p + 4 > end:
                self.error = f"a record at byte {p} is cut"
                return
            (hl,) = unpack("<I", raw, p)
            if p + 8 + hl > end:
                self.error = f"the record header at byte {p} is cut"
                return
            (dl,) = unpack("<I", raw, p + 4 + hl)
            d0 = p + 8 + hl
            f = _fields(raw, p + 4, p + 4 + hl)
            op = raw[f["op"][0]] if "op" in f else -1
            if d0 + dl > end:
                if top and op == 0x05 and _value(raw, f, "compression") in ("none", ""):
                    self.records(raw, arr, d0, end, False, bi)  # the whole records of a cut chunk
                    self.error = f"the chunk at byte {p} is cut after {end - d0} of {dl} bytes"
                else:
                    self.error = f"the record at byte {p} is cut"
                return
            if op == 0x02 and "conn" in f and "time" in f:
                step = 8 + hl + dl
                conn_off = f["conn"][0] - p
                time_off = f["time"][0] - p
                op_off = f["op"][0] - p
                run = 1
                if slow == 0 and (end - p) // step > 1:
                    k = min((end - p) // step, probe)
                    cand = p + step * np.arange(k, dtype=np.int64)
                    good = (_u32(arr, cand) == hl) & (_u32(arr, cand + 4 + hl) == dl)
                    good &= arr[cand + op_off] == 0x02
                    good &= arr[cand + conn_off - 1] == 0x3D  # '=' before the value
                    good &= arr[cand + time_off - 1] == 0x3D
                    run = k if good.all() else max(int(np.argmin(good)), 1)
                    if run == k:
                        probe = min(probe * 4, 1 << 16)
                    elif run < 8:
                        probe, slow = 64, 256
                q = p + step * np.arange(run, dtype=np.int64)
                conn = _u32(arr, q + conn_off)
                t = arr[(q + time_off)[:, None] + np.arange(8)].view("<u4")
                ns = t[:, 0].astype(np.int64) * 1_000_000_000 + t[:, 1].astype(np.int64)
                self.parts.append((bi, conn, ns, q + 8 + hl, np.full(run, dl, np.int64)))
                slow = max(slow - 1, 0)
                p += run * step
                continue
            if op == 0x07 and "conn" in f and "topic" in f:
                cid = unpack("<I", raw, f["conn"][0])[0]
                if cid not in self.topics:
                    self.topics[cid] = _value(raw, f, "topic")
                    ch = _fields(raw, d0, d0 + dl)
                    self.types[cid] = (_value(raw, ch, "type"), _value(raw, ch, "message_definition"))
            elif op == 0x05 and top:
                comp = _value(raw, f, "compression")
                scan_chunk(self, raw, arr, d0, d0 + dl, bi, p,
                           None if comp in ("none", "") else decompress_chunk, comp)
                if self.error:
                    return
            p = d0 + dl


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
    joined, base = join_buffers(sc.bufs, sorted({p[0] for p in sc.parts}))
    per: dict[str, list] = {}
    for bi, conn, t, q, n in sc.parts:
        for c in np.unique(conn).tolist():
            if c not in sc.topics:
                continue
            sel = conn == c
            per.setdefault(sc.topics[c], []).append((t[sel], q[sel] + base[bi], n[sel]))
    out: dict[str, tuple[Payloads, np.ndarray]] = {}
    for topic, lst in per.items():
        out[topic] = time_sorted_payloads(joined, lst)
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

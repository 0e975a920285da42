"""Raw message payloads of MCAP files without a Python object per message.

rosbags yields one ``(connection, time, bytes)`` tuple per message through a heap merge
(~270,000 messages/s). Here one compiled walk per file or decompressed chunk
(:func:`~._scankernels.walk_mcap`) locates every message record, whatever the messages'
sizes and the channels' interleaving, and the payloads stay where they are: the returned
:class:`~._bulk.Payloads` point into the file's bytes (uncompressed chunks) or into the decompressed chunks, so
that :func:`~._bulk.decode_bulk` can gather fields straight from them.

Spec: https://mcap.dev/spec (records: opcode u8, length u64, content; Message =
channel_id u16, sequence u32, log_time u64, publish_time u64, data).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._bulk import Payloads, grouped_messages, scan_chunks, scan_file
from ._scankernels import WALK_BAD, WALK_CUT, WALK_CUT_HEADER, Walk, walk_mcap

__all__ = ["McapChannel", "read_mcap_payloads"]

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END, OP_FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0F, 0x02


@dataclass(frozen=True)
class McapChannel:
    """One MCAP channel with its messages' payloads (sorted by log time)."""

    topic: str
    schema_name: str
    schema_encoding: str
    """'ros2msg', 'ros2idl', '' (none)..."""
    schema_data: str
    """The message definition text embedded in the file."""
    payloads: Payloads
    log_time_ns: np.ndarray
    """(N,) int64 log (receive) time of each message, ns."""


def _string(data: bytes, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, off)
    return data[off + 4 : off + 4 + n].decode("utf-8", "replace"), off + 4 + n


def _decompress(data: bytes, kind: str, size: int) -> bytes:
    if kind == "":
        return data
    if kind == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            try:
                from backports import zstd  # type: ignore[import-not-found,no-redef]
            except ImportError:
                import zstandard

                return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        return zstd.decompress(data)
    if kind == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported MCAP chunk compression {kind!r}")


class _Scanner:
    def __init__(self) -> None:
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, tuple[str, int]] = {}
        self.bufs: list[np.ndarray] = []
        self.parts: list[tuple[int, Walk]] = []
        """(buffer number, the messages a walk found in it)."""
        self.error: str | None = None

    def records(self, raw: bytes, arr: np.ndarray, start: int, end: int, top: bool, bi: int) -> None:
        """The records in ``arr[start:end]`` (buffer number ``bi``, bytes ``raw``): the
        messages located by one compiled walk (:func:`~._scankernels.walk_mcap`), the
        schema, channel and chunk records it lists read here."""
        w = walk_mcap(arr, start, end, top)
        self.parts.append((bi, w))
        unpack = struct.unpack_from
        chunks = []
        corrupt = None
        for op, p, ln in zip(w.op.tolist(), w.pos.tolist(), w.length.tolist(), strict=True):
            c0 = p + 9
            if op == OP_SCHEMA:
                sid = unpack("<H", raw, c0)[0]
                name, o = _string(raw, c0 + 2)
                enc, o = _string(raw, o)
                (dlen,) = unpack("<I", raw, o)
                self.schemas[sid] = (name, enc, raw[o + 4 : o + 4 + dlen].decode("utf-8", "replace"))
            elif op == OP_CHANNEL:
                cid, sid = unpack("<HH", raw, c0)
                topic, _ = _string(raw, c0 + 4)
                self.channels[cid] = (topic, sid)
            elif op == OP_CHUNK and top:
                usize = unpack("<Q", raw, c0 + 16)[0]
                kind, off = _string(raw, c0 + 28)
                (clen,) = unpack("<Q", raw, off)
                body0 = off + 8
                if body0 + clen > c0 + ln:
                    corrupt = p
                    break
                chunks.append((p, body0, body0 + clen, None if kind == "" else _decompress,
                               (kind, usize)))
        bad = scan_chunks(self, raw, arr, bi, chunks) if chunks else None
        if bad is None and corrupt is not None:
            bad = corrupt
            self.error = f"the chunk at byte {corrupt} is corrupt"
        if bad is not None:  # nothing after the damage: drop the later top-level messages
            self.parts[self.parts.index((bi, w))] = (bi, w.head(int(np.count_nonzero(w.q < bad))))
            return
        p = w.stop
        if w.status == WALK_CUT_HEADER:
            self.error = f"a record header at byte {p} is cut"
        elif w.status == WALK_CUT:
            (ln,) = unpack("<Q", raw, p + 1)
            self.error = f"the record at byte {p} is cut ({end - p - 9} of {ln} bytes)"
        elif w.status == WALK_BAD:
            self.error = f"the message record at byte {p} is shorter than its fixed fields"


def read_mcap_payloads(path: Path) -> tuple[dict[int, McapChannel], str | None]:
    """Every channel's payloads and log times, and the damage found (None if intact)."""
    sc = scan_file(path, MAGIC, _Scanner(), "not an MCAP file")
    by_ch = grouped_messages(sc.bufs, sc.parts, {cid: cid for cid in sc.channels})
    out: dict[int, McapChannel] = {}
    for cid, (topic, sid) in sc.channels.items():
        payloads, log_time = by_ch[cid]
        name, enc, data = sc.schemas.get(sid, ("", "", ""))
        out[cid] = McapChannel(
            topic=topic,
            schema_name=name,
            schema_encoding=enc,
            schema_data=data,
            payloads=payloads,
            log_time_ns=log_time,
        )
    return out, sc.error

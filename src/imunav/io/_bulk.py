"""Bulk decoding of ROS 1 / CDR messages with numpy: one pass per field over all messages.

rosbags deserialises one message at a time into Python objects (~50,000 messages/s).
Here the byte position of every field is computed for all N messages at once from the
message definition (an (N,) int64 array that advances field by field: a constant for
fixed-size fields, the stored length for strings and sequences), and the wanted numeric
fields are gathered from the concatenated payloads with one fancy index each.

Only little-endian CDR (the encapsulation every ROS 2 middleware writes) and ROS 1
serialisation are handled; :class:`BulkUnsupported` is raised for anything else (a
sequence of variable-size structs, big-endian CDR), and the caller falls back to
rosbags' deserialiser. Every payload's decoded end must equal its length: a layout
that does not consume every byte of every payload is rejected (:class:`LayoutMismatch`).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._scankernels import gather_fields, gather_rows, readonly

__all__ = [
    "BulkUnsupported",
    "LayoutMismatch",
    "StrColumn",
    "Payloads",
    "join_buffers",
    "map_file",
    "scan_file",
    "scan_chunks",
    "grouped_messages",
    "concat_payloads",
    "decode_bulk",
    "decode_slow",
    "leaf_paths",
]

_PRIM: dict[str, tuple[str, int]] = {
    "bool": ("u1", 1),
    "byte": ("u1", 1),
    "char": ("u1", 1),
    "int8": ("i1", 1),
    "uint8": ("u1", 1),
    "int16": ("<i2", 2),
    "uint16": ("<u2", 2),
    "int32": ("<i4", 4),
    "uint32": ("<u4", 4),
    "int64": ("<i8", 8),
    "uint64": ("<u8", 8),
    "float32": ("<f4", 4),
    "float64": ("<f8", 8),
}

_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4


class BulkUnsupported(Exception):
    """The layout cannot be bulk-decoded; use :func:`decode_slow`."""


class LayoutMismatch(Exception):
    """The payloads do not follow the layout (a field runs past the end or bytes are left)."""


@dataclass(frozen=True, eq=False)
class Payloads:
    """N raw message payloads concatenated into one buffer."""

    buf: np.ndarray
    """(total,) uint8: all payloads back to back."""
    start: np.ndarray
    """(N,) int64: offset of each payload in ``buf``."""
    length: np.ndarray
    """(N,) int64: length of each payload, bytes."""

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def raw(self, i: int) -> bytes:
        s = int(self.start[i])
        return self.buf[s : s + int(self.length[i])].tobytes()


def concat_payloads(raws: Sequence[bytes | memoryview]) -> Payloads:
    """Concatenate payloads (one join, no per-message numpy work)."""
    length = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
    start = np.zeros(len(raws), dtype=np.int64)
    if len(raws) > 1:
        np.cumsum(length[:-1], out=start[1:])
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8)
    return Payloads(buf=buf, start=start, length=length)


def map_file(path: Path):
    """The file's bytes: memory-mapped when large (no copy; pages read as touched)."""
    import mmap

    size = path.stat().st_size
    if size < (8 << 20):
        return path.read_bytes()
    with path.open("rb") as f:
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)


def scan_file(path: Path, magic: bytes, scanner, what: str):
    """``scanner`` (with ``bufs`` and ``records(raw, arr, start, end, top, buf_index)``) run
    over the whole file after its ``magic`` bytes; ValueError ``what`` without them."""
    raw = map_file(path)
    if raw[: len(magic)] != magic:
        raise ValueError(f"{path}: {what}")
    arr = np.frombuffer(raw, np.uint8)
    scanner.bufs.append(arr)
    scanner.records(raw, arr, len(magic), len(raw), True, 0)
    return scanner


Chunk = tuple[int, int, int, Callable[..., bytes] | None, tuple]
"""(byte of the chunk record, first and end byte of its body, decompress or None, its
extra arguments)."""


def _workers() -> int:
    import os

    try:
        return max(1, min(8, len(os.sched_getaffinity(0))))
    except AttributeError:  # not on Linux
        return max(1, min(8, os.cpu_count() or 1))


def scan_chunks(scanner, raw, arr: np.ndarray, buf_index: int, chunks: Sequence[Chunk]) -> int | None:
    """The records of the chunks of a file, in file order: each scanned in place (no
    ``decompress``) or from ``decompress(raw[start:end], *args)``, kept as a new buffer.

    Compressed chunks are decompressed on a thread per core (lz4, zstd and bz2 release the
    GIL while they work: bz2 runs at ~15 MB/s a core, the bulk of a bz2 bag's import).
    The first chunk that fails to decompress (or whose records the scanner finds damaged)
    sets ``scanner.error`` and ends the scan; its byte position is returned (None if all
    were read)."""
    def inflate(c: Chunk):
        _, start, end, fn, args = c
        if fn is None:
            return None
        try:
            return fn(raw[start:end], *args)
        except Exception as err:  # any codec error: the damage is reported, not raised
            return err

    packed = [c for c in chunks if c[3] is not None]
    if len(packed) > 1 and _workers() > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(_workers()) as ex:
            done = dict(zip((c[0] for c in packed), ex.map(inflate, packed), strict=True))
    else:
        done = {c[0]: inflate(c) for c in packed}
    for c in chunks:
        where, start, end, fn, _ = c
        if fn is None:
            scanner.records(raw, arr, start, end, False, buf_index)
        else:
            inner = done.pop(where)
            if isinstance(inner, Exception):
                scanner.error = f"the chunk at byte {where} cannot be decompressed ({inner})"
            else:
                scanner.bufs.append(np.frombuffer(inner, np.uint8))
                scanner.records(inner, scanner.bufs[-1], 0, len(inner), False,
                                len(scanner.bufs) - 1)
        if scanner.error:
            return where
    return None


def join_buffers(bufs: Sequence[np.ndarray], used: Sequence[int]) -> tuple[np.ndarray, dict[int, int]]:
    """One buffer for payloads spread over a file and its decompressed chunks: the file
    itself (``bufs[0]``) when every message is in it, else the ``used`` buffers joined;
    and the offset of each used buffer in it."""
    if list(used) in ([0], []):
        return bufs[0], {0: 0}
    base: dict[int, int] = {}
    off = 0
    for i in used:
        base[i] = off
        off += bufs[i].size
    return np.concatenate([bufs[i] for i in used]), base


def grouped_messages(bufs: Sequence[np.ndarray], parts: Sequence[tuple[int, object]],
                     group_of: Mapping[int, Hashable]) -> dict[Hashable, tuple[Payloads, np.ndarray]]:
    """group -> (payloads, log times ns) sorted by time (stable: equal times keep the file
    order), from the messages that record walks found in the buffers ``bufs``.

    ``parts`` are (buffer number, walk) with the walk's (M,) int64 arrays ``ch`` (channel or
    connection id), ``t`` (log time ns), ``q`` and ``n`` (payload start in its buffer and
    length); ``group_of`` maps each id to its group (topic, channel); other ids are dropped.
    Whole-array work: one concatenation, one mask and one sort per group.
    """
    parts = [(bi, w) for bi, w in parts if w.ch.size]
    joined, base = join_buffers(bufs, sorted({bi for bi, _ in parts}))
    z = np.zeros(0, np.int64)
    if parts:
        ch = np.concatenate([w.ch for _, w in parts])
        t = np.concatenate([w.t for _, w in parts])
        q = np.concatenate([w.q + base[bi] for bi, w in parts])
        n = np.concatenate([w.n for _, w in parts])
    else:
        ch = t = q = n = z
    ids: dict[Hashable, list[int]] = {}
    for cid, g in group_of.items():
        ids.setdefault(g, []).append(cid)
    out: dict[Hashable, tuple[Payloads, np.ndarray]] = {}
    for g, members in ids.items():
        sel = ch == members[0] if len(members) == 1 else np.isin(ch, members)
        tg = t[sel]
        order = np.argsort(tg, kind="stable")
        out[g] = Payloads(buf=joined, start=q[sel][order], length=n[sel][order]), tg[order]
    return out


@dataclass(frozen=True, eq=False)
class StrColumn:
    """A string field of N messages, kept as byte ranges until asked for."""

    buf: np.ndarray
    """(total,) uint8: the payload buffer."""
    start: np.ndarray
    """(N,) int64: first byte of each string."""
    length: np.ndarray
    """(N,) int64: length in bytes (without a terminating NUL)."""

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def get(self, i: int) -> str:
        s = int(self.start[i])
        return self.buf[s : s + int(self.length[i])].tobytes().decode("utf-8", "replace")

    def lines(self) -> list[bytes]:
        """The strings as bytes without trailing CR/LF/space (raw sentences for the parsers)."""
        n = self.length.copy()
        for _ in range(3):
            last = self.buf[np.maximum(self.start + n - 1, 0)]
            trim = (n > 0) & ((last == 10) | (last == 13) | (last == 32))
            if not trim.any():
                break
            n -= trim
        mv = memoryview(self.buf)
        return [mv[s : s + k].tobytes() for s, k in zip(self.start.tolist(), n.tolist(), strict=True)]

    def tolist(self, index: np.ndarray | None = None) -> list[str]:
        mv = self.buf.tobytes() if self.buf.size < (1 << 16) else memoryview(self.buf)
        st = self.start if index is None else self.start[index]
        ln = self.length if index is None else self.length[index]
        out = []
        for s, n in zip(st.tolist(), ln.tolist(), strict=True):
            out.append(bytes(mv[s : s + n]).decode("utf-8", "replace"))
        return out


Column = np.ndarray | StrColumn


def _gather(buf: np.ndarray, pos: np.ndarray, dtype: str, size: int, count: int = 1) -> np.ndarray:
    """Values of ``dtype`` at byte positions ``pos``: (N,) or (N, count).

    One compiled copy of ``size * count`` bytes per position (:func:`~._scankernels.
    gather_rows`): positions of messages of different sizes, or of interleaved topics,
    have no common stride for a strided view, and a fancy index of the bytes builds an
    (N, width) index array first.
    """
    width = size * count
    n = pos.shape[0]
    out = np.empty((n, count), dtype=dtype)
    if n:
        if int(pos.min()) < 0 or int(pos.max()) + width > buf.shape[0]:
            raise LayoutMismatch("a field lies outside the payload buffer")
        gather_rows(readonly(buf), np.ascontiguousarray(pos, dtype=np.int64),
                    out.view(np.uint8).reshape(n, width))
    return out[:, 0] if count == 1 else out


def leaf_paths(fielddefs: dict, msgtype: str, prefix: str = "") -> list[tuple[str, str]]:
    """(dotted path, leaf type) of every field, depth first; arrays as 'float64[9]'."""
    out: list[tuple[str, str]] = []
    for name, (kind, detail) in fielddefs[msgtype][1]:
        path = f"{prefix}{name}"
        if kind == _BASE:
            out.append((path, detail[0]))
        elif kind == _NAME:
            out.extend(leaf_paths(fielddefs, detail, path + "."))
        elif kind == _ARRAY:
            sub, n = detail
            out.append((path, f"{_typename(sub)}[{n}]"))
        else:
            sub, _ = detail
            out.append((path, f"{_typename(sub)}[]"))
    return out


def _typename(desc: tuple) -> str:
    kind, detail = desc
    if kind == _BASE:
        return detail[0]
    if kind == _NAME:
        return detail
    return "?"


Rel = int | np.ndarray
"""A field position relative to each payload's start: one int when every message has the
same layout up to that field (the common case), else an (N,) array."""


def _uniform(x: np.ndarray) -> Rel:
    return int(x[0]) if x.size and bool(np.all(x == x[0])) else x


class _Walker:
    """Advances the (relative) position of every message through a message definition."""

    def __init__(
        self,
        fielddefs: dict,
        pay: Payloads,
        cdr: bool,
        want: Callable[[str], bool],
    ) -> None:
        self.fd = fielddefs
        self.buf = pay.buf
        self.cdr = cdr
        self.base = pay.start + 4 if cdr else pay.start
        self.size = pay.length - 4 if cdr else pay.length
        """(N,) bytes after ``base`` in each payload."""
        self.min_size = int(self.size.min())
        self.want = want
        self.out: dict[str, Column] = {}
        self.pending: list[tuple[Rel, str, int, int, list[tuple[str, int | None]]]] = []
        """Wanted fields not gathered yet: (rel, dtype, size, count, [(path, column)])."""

    # -- positions
    def gather(self, rel: Rel, dt: str, size: int, count: int = 1) -> np.ndarray:
        """The values now (string lengths and sequence counts, which the walk needs)."""
        return _gather(self.buf, self.base + rel, dt, size, count)

    def take(self, rel: Rel, dt: str, size: int, count: int, keys: list[tuple[str, int | None]]
             ) -> None:
        """A wanted field (or run of fields: ``keys`` (path, column)) gathered later by
        :meth:`flush`, together with every other wanted field."""
        self.pending.append((rel, dt, size, count, keys))

    def flush(self) -> None:
        """Gather every pending field in one compiled pass over the messages
        (:func:`~._scankernels.gather_fields`): each message's bytes are read once, in
        file order, instead of once per field (each pass a cache miss per message)."""
        if not self.pending:
            return
        n = self.base.shape[0]
        j = len(self.pending)
        relc = np.zeros(j, np.int64)
        reli = np.full(j, -1, np.int64)
        widths = np.array([size * count for _, _, size, count, _ in self.pending], np.int64)
        offs = np.zeros(j, np.int64)
        np.cumsum(widths[:-1], out=offs[1:])
        rels = [r for r, *_ in self.pending if isinstance(r, np.ndarray)]
        rel_rows = np.empty((len(rels), n), np.int64)
        k = 0
        bmin, bmax = (int(self.base.min()), int(self.base.max())) if n else (0, 0)
        inside = True
        for i, (rel, *_rest) in enumerate(self.pending):
            w = int(widths[i])
            if isinstance(rel, np.ndarray):
                rel_rows[k] = rel
                reli[i] = k
                k += 1
                pos = self.base + rel
                inside &= bool(n == 0 or (pos.min() >= 0 and (pos + w).max() <= self.buf.shape[0]))
            else:
                relc[i] = rel
                inside &= n == 0 or (bmin + rel >= 0 and bmax + rel + w <= self.buf.shape[0])
        if not inside:
            raise LayoutMismatch("a field lies outside the payload buffer")
        raw = np.empty((n, int(widths.sum())), np.uint8)
        gather_fields(readonly(self.buf), np.ascontiguousarray(self.base, dtype=np.int64),
                      relc, reli, rel_rows, widths, offs, raw)
        for i, (_, dt, size, count, keys) in enumerate(self.pending):
            o = int(offs[i])
            vals = np.ascontiguousarray(raw[:, o : o + size * count]).view(dt)
            for path, c in keys:
                self.out[path] = vals[:, c] if c is not None else (vals[:, 0] if count == 1 else vals)
        self.pending.clear()

    def check(self, rel: Rel, nbytes: int | np.ndarray) -> None:
        if isinstance(rel, int) and isinstance(nbytes, int):
            bad = rel + nbytes > self.min_size
        else:
            bad = bool(np.any(rel + nbytes > self.size))
        if bad:
            raise LayoutMismatch("a field runs past the end of a payload")

    def align(self, rel: Rel, a: int) -> Rel:
        if not self.cdr or a <= 1:
            return rel
        return (rel + (a - 1)) & ~(a - 1)

    # -- the walk
    def struct(self, msgtype: str, rel: Rel, prefix: str) -> Rel:
        fields = self.fd[msgtype][1]
        if not fields and self.cdr:  # empty struct: one placeholder byte in CDR
            return rel + 1
        i = 0
        while i < len(fields):
            name, desc = fields[i]
            # a run of wanted primitive fields of one type (x, y, z...): one gather, since
            # each message's values then come from one cache line instead of several
            j = i
            if desc[0] == _BASE and desc[1][0] in _PRIM and self.want(f"{prefix}{name}"):
                typ = desc[1][0]
                while (j + 1 < len(fields) and fields[j + 1][1][0] == _BASE
                       and fields[j + 1][1][1][0] == typ
                       and self.want(f"{prefix}{fields[j + 1][0]}")):
                    j += 1
            if j > i:
                dt, size = _PRIM[desc[1][0]]
                rel = self.align(rel, size)
                k = j - i + 1
                self.check(rel, size * k)
                self.take(rel, dt, size, k, [(f"{prefix}{fields[i + c][0]}", c) for c in range(k)])
                rel = rel + size * k
                i = j + 1
                continue
            rel = self.field(desc, rel, f"{prefix}{name}")
            i += 1
        return rel

    def field(self, desc: tuple, rel: Rel, path: str) -> Rel:
        kind, detail = desc
        if kind == _BASE:
            typ = detail[0]
            if typ in ("string", "wstring"):
                if typ == "wstring":
                    raise BulkUnsupported("wstring")
                return self.string(rel, path)
            dt, size = _PRIM[typ]
            rel = self.align(rel, size)
            self.check(rel, size)
            if self.want(path):
                self.take(rel, dt, size, 1, [(path, None)])
            return rel + size
        if kind == _NAME:
            return self.struct(detail, rel, path + ".")
        sub, n = detail
        count: Rel | None
        if kind == _SEQUENCE:
            rel = self.align(rel, 4)
            self.check(rel, 4)
            count = _uniform(self.gather(rel, "<u4", 4).astype(np.int64))
            rel = rel + 4
        else:
            count = None
        skind, sdetail = sub
        if skind == _BASE and sdetail[0] not in ("string", "wstring"):
            dt, size = _PRIM[sdetail[0]]
            if count is None:
                rel = self.align(rel, size)
                self.check(rel, size * n)
                if self.want(path):
                    self.take(rel, dt, size, n, [(path, None)])
                return rel + size * n
            if isinstance(count, int):
                if count > 0:
                    rel = self.align(rel, size)
                    self.check(rel, count * size)
                    if self.want(path):
                        self.take(rel, dt, size, count, [(path, None)])
                return rel + count * size
            if self.cdr and size > 1:
                rel = np.where(count > 0, self.align(rel, size), rel)
            self.check(rel, count * size)
            return _uniform(rel + count * size)
        # arrays / sequences of strings or structs
        if count is None:
            for i in range(n):
                rel = self.field(sub, rel, f"{path}.{i}")
            return rel
        if isinstance(count, int):
            for i in range(count):
                rel = self.field(sub, rel, f"{path}.{i}")
            return rel
        raise BulkUnsupported(f"{path}: sequence of variable-size elements")

    def string(self, rel: Rel, path: str) -> Rel:
        rel = self.align(rel, 4)
        self.check(rel, 4)
        n = self.gather(rel, "<u4", 4).astype(np.int64)
        rel = rel + 4
        self.check(rel, n)
        if self.want(path):
            strlen = np.maximum(n - 1, 0) if self.cdr else n
            start = self.base + rel
            self.out[path] = StrColumn(self.buf, start, strlen)
        return _uniform(rel + n)


def decode_bulk(
    pay: Payloads,
    fielddefs: dict,
    msgtype: str,
    cdr: bool,
    want: Callable[[str], bool] | None = None,
) -> dict[str, Column]:
    """Decode the fields of N payloads of one type at once.

    Args:
        pay: the concatenated payloads.
        fielddefs: a rosbags typestore's ``fielddefs``.
        msgtype: the message type of every payload.
        cdr: True for ROS 2 CDR payloads (with their 4-byte encapsulation header),
            False for ROS 1.
        want: which dotted field paths to return (default all).

    Returns:
        dotted path -> (N,) or (N, k) array for numbers, :class:`StrColumn` for strings.

    Raises:
        BulkUnsupported: big-endian CDR or a layout with variable-size struct sequences.
        LayoutMismatch: the payloads are not of this layout (not every byte consumed).
    """
    n = len(pay)
    if n == 0:
        return {}
    if cdr:
        if np.any(pay.length < 4):
            raise LayoutMismatch("payload shorter than the CDR header")
        kind = pay.buf[pay.start + 1]
        if np.any(kind != 1) or np.any(pay.buf[pay.start] != 0):
            raise BulkUnsupported("not little-endian plain CDR")
    w = _Walker(fielddefs, pay, cdr, want or (lambda _p: True))
    rel = w.struct(msgtype, 0, "")
    size = w.size
    if cdr:
        # CDR payloads may be padded to a multiple of 4 bytes after the last field
        ok = (rel <= size) & (size - rel < 4)
    else:
        ok = rel == size
    if not np.all(ok):
        bad = int(np.count_nonzero(~np.broadcast_to(ok, size.shape)))
        raise LayoutMismatch(f"{bad} of {n} payloads are not of this layout")
    w.flush()
    return w.out


def decode_slow(
    raws: Sequence[bytes],
    deserialize: Callable[[bytes], object],
    paths: Sequence[str],
) -> dict[str, Column | list[str]]:
    """The same columns as :func:`decode_bulk`, from per-message deserialisation.

    ``paths`` lists the dotted leaf paths wanted (numbers or strings). The fallback for
    layouts :func:`decode_bulk` cannot handle, and its independent oracle in tests.
    """
    msgs = [deserialize(r) for r in raws]
    out: dict[str, Column | list[str]] = {}
    for path in paths:
        parts = path.split(".")

        def get(m: object, parts: list[str] = parts) -> object:
            for p in parts:
                m = m[int(p)] if p.isdigit() else getattr(m, p)
            return m

        vals = [get(m) for m in msgs]
        if vals and isinstance(vals[0], str):
            out[path] = vals
        else:
            out[path] = np.asarray(vals)
    return out

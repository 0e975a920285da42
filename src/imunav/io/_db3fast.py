"""Raw message payloads of ROS 2 sqlite3 bags (``.db3``) without a Python object per message.

Python's sqlite3 module returns one tuple and one ``bytes`` per row: reading the
``messages`` table of a one-hour 40 Hz drive (184,000 rows) takes 0.35 s for the data
column alone and 1.6 s split by topic in time order. Here the table's B-tree is walked by
one compiled kernel over the file's bytes (SQLite file format,
https://www.sqlite.org/fileformat2.html: table B-tree pages 0x05 interior / 0x0D leaf,
cells ``varint payload size, varint rowid, record``, records ``varint header size, serial
types, values``, overflow pages for large payloads) and the payloads stay in the file's
bytes, as :mod:`._mcapfast` does for MCAP.

The sqlite3 module still answers what is small (the schema of ``messages``, the
``topics`` and ``message_definitions`` tables, the row count) and the walk is used only
when the file is exactly what the module sees: no write-ahead log or hot journal beside
it (a killed recorder's last rows live there) and as many rows found as ``count(*)``;
otherwise the module reads the rows (:func:`read_db3_rows`). A file without the rosbag2
column layout ``(id INTEGER PRIMARY KEY, topic_id, timestamp, data)`` is left to rosbags.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
from numba import njit

from .._jit import B1, I8, I8_1D, I8_2D, U1_1D, U1_1D_RO, kernel
from ..errors import FormatError
from ._bulk import Payloads, concat_payloads, grouped_messages, map_file
from ._scankernels import Walk, readonly

__all__ = ["read_db3_payloads", "read_db3_rows", "Db3Topic"]

_MAGIC = b"SQLite format 3\x00"
_OK, _BAD = 0, 1


@njit(cache=True, inline="always")
def _varint(buf, p):  # pragma: no cover - compiled
    """(value, position after) of a SQLite varint (big-endian base 128, 9 bytes max)."""
    v = np.int64(0)
    for i in range(8):
        c = np.int64(buf[p + i])
        v = (v << 7) | (c & 0x7F)
        if c < 0x80:
            return v, p + i + 1
    return (v << 8) | np.int64(buf[p + 8]), p + 9


@njit(cache=True, inline="always")
def _be(buf, p, k):  # pragma: no cover - compiled
    """Big-endian unsigned integer of k bytes."""
    v = np.int64(0)
    for i in range(k):
        v = (v << 8) | np.int64(buf[p + i])
    return v


@njit(cache=True, inline="always")
def _int_size(st):  # pragma: no cover - compiled
    """Bytes of an integer serial type (1-6, 8, 9), -1 if ``st`` is not an integer."""
    if st >= 1 and st <= 4:
        return st
    if st == 5:
        return 6
    if st == 6:
        return 8
    if st == 8 or st == 9:
        return 0
    return -1


@njit(cache=True, inline="always")
def _int_value(buf, p, st):  # pragma: no cover - compiled
    if st == 8:
        return np.int64(0)
    if st == 9:
        return np.int64(1)
    k = _int_size(st)
    v = _be(buf, p, k)
    if k < 8 and v >= (np.int64(1) << (8 * k - 1)):  # two's complement
        v -= np.int64(1) << (8 * k)
    return v


@kernel(U1_1D_RO, I8, I8, I8, I8, B1, I8_1D, I8_1D, I8_1D, I8_1D, I8_2D)
def _walk(buf, page_size, usable, root, npages, fill, tid, ts, q, n, ovf):  # pragma: no cover
    """Leaf cells of the table B-tree at ``root`` in rowid order. Per row: topic id,
    timestamp, blob start in ``buf`` and length (``fill``: written into arrays sized by
    the row count from sqlite, a row beyond them is an error); a blob that continues on overflow pages
    gets ``q = -1 - k`` and ``ovf[k] = (cell payload start, local bytes, payload size,
    blob offset in the payload)``. Returns (rows, overflow rows, status)."""
    m = 0
    k = 0
    stack = np.empty(npages + 1, np.int64)
    top = 0
    stack[0] = root
    seen = 0
    x_max = usable - 35
    m_min = ((usable - 12) * 32) // 255 - 23
    while top >= 0:
        page = stack[top]
        top -= 1
        seen += 1
        if page < 1 or page > npages or seen > npages:
            return m, k, _BAD
        base = (page - 1) * page_size
        h = base + (100 if page == 1 else 0)
        kind = buf[h]
        ncell = _be(buf, h + 3, 2)
        if kind == 0x05:  # interior: children left to right, then the right-most
            if top + ncell + 2 > stack.shape[0]:
                return m, k, _BAD
            top += 1
            stack[top] = _be(buf, h + 8, 4)
            for c in range(ncell - 1, -1, -1):
                cp = base + _be(buf, h + 12 + 2 * c, 2)
                top += 1
                stack[top] = _be(buf, cp, 4)
            continue
        if kind != 0x0D:
            return m, k, _BAD
        for c in range(ncell):
            cp = base + _be(buf, h + 8 + 2 * c, 2)
            size, p = _varint(buf, cp)
            _, p = _varint(buf, p)  # rowid
            local = size
            if size > x_max:
                kk = m_min + (size - m_min) % (usable - 4)
                local = kk if kk <= x_max else m_min
            if p + local > base + page_size:
                return m, k, _BAD
            hs, r = _varint(buf, p)
            if hs > local:
                return m, k, _BAD
            st0, r = _varint(buf, r)
            st1, r = _varint(buf, r)
            st2, r = _varint(buf, r)
            st3, r = _varint(buf, r)
            s1 = _int_size(st1)
            s2 = _int_size(st2)
            if st0 != 0 or s1 < 0 or s2 < 0 or st3 < 12 or st3 % 2 != 0 or r != p + hs:
                return m, k, _BAD
            v = p + hs
            dofs = hs + s1 + s2
            dlen = (st3 - 12) // 2
            if dofs + dlen != size:
                return m, k, _BAD
            if fill:
                if m >= tid.shape[0]:
                    return m, k, _BAD
                tid[m] = _int_value(buf, v, st1)
                ts[m] = _int_value(buf, v + s1, st2)
                n[m] = dlen
                if local == size:
                    q[m] = p + dofs
                else:
                    q[m] = -1 - k
                    ovf[k, 0] = p
                    ovf[k, 1] = local
                    ovf[k, 2] = size
                    ovf[k, 3] = dofs
            if local != size:
                k += 1
            m += 1
    return m, k, _OK


@kernel(U1_1D_RO, I8, I8, I8, I8_2D, I8_1D, U1_1D)
def _overflow(buf, page_size, usable, npages, ovf, dest, out):  # pragma: no cover
    """Each overflowing payload ``ovf[k]`` copied whole to ``out[dest[k]:]`` (its local
    part, then the overflow chain: u32 next page, ``usable - 4`` bytes). False if a chain
    is broken."""
    for k in range(ovf.shape[0]):
        p, local, size = ovf[k, 0], ovf[k, 1], ovf[k, 2]
        o = dest[k]
        for i in range(local):
            out[o + i] = buf[p + i]
        done = local
        page = _be(buf, p + local, 4)
        hops = 0
        while done < size:
            hops += 1
            if page < 1 or page > npages or hops > npages:
                return False
            b = (page - 1) * page_size
            take = min(usable - 4, size - done)
            for i in range(take):
                out[o + done + i] = buf[b + 4 + i]
            done += take
            page = _be(buf, b, 4)
    return True


class Db3Topic:
    """One row of the ``topics`` table with its message definition (if the bag has it)."""

    __slots__ = ("id", "name", "msgtype", "encoding", "msgdef")

    def __init__(self, tid: int, name: str, msgtype: str, encoding: str, msgdef: str) -> None:
        self.id, self.name, self.msgtype, self.encoding, self.msgdef = (
            tid, name, msgtype, encoding, msgdef)


def _connect(path: Path) -> sqlite3.Connection:
    try:  # read-only, still honouring a write-ahead log left by the recorder
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        con.execute("SELECT 1 FROM messages LIMIT 1").fetchall()
        return con
    except sqlite3.Error:  # e.g. a read-only folder where no -shm can be made
        return sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)


def read_db3_rows(files: list[Path]) -> dict[str, tuple[Payloads, np.ndarray]]:
    """topic -> (payloads, receive ns) by the sqlite3 module (one query per file, a Python
    object per row): for files the walk must not read (a write-ahead log beside them)."""
    per: dict[str, tuple[list, list]] = {}
    for f in files:
        try:
            con = _connect(f)
            try:
                names = dict(con.execute("SELECT id, name FROM topics").fetchall())
                rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp")
                for tid, ts, data in rows:
                    lst = per.setdefault(names.get(tid, ""), ([], []))
                    lst[0].append(data)
                    lst[1].append(ts)
            finally:
                con.close()
        except sqlite3.Error as err:
            raise FormatError(f"{f}: cannot read the sqlite3 bag ({err})") from err
    return {t: (concat_payloads(d), np.asarray(ts, dtype=np.int64)) for t, (d, ts) in per.items()}


def _tables(path: Path) -> tuple[int, int, list[Db3Topic]] | None:
    """(root page of messages, row count, topics) by the sqlite3 module; None when the
    layout is not rosbag2's."""
    con = _connect(path)
    try:
        cols = [r[1] for r in con.execute("PRAGMA table_info(messages)").fetchall()]
        if cols != ["id", "topic_id", "timestamp", "data"]:
            return None
        pk = [r for r in con.execute("PRAGMA table_info(messages)").fetchall() if r[5]]
        if [r[1] for r in pk] != ["id"] or pk[0][2].upper() != "INTEGER":
            return None
        root = con.execute("SELECT rootpage FROM sqlite_master WHERE type='table' AND "
                           "name='messages'").fetchone()[0]
        count = con.execute("SELECT count(*) FROM messages").fetchone()[0]
        names = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        defs: dict[str, tuple[str, str]] = {}
        if "message_definitions" in names:
            for typ, enc, text in con.execute("SELECT topic_type, encoding, "
                                              "encoded_message_definition FROM message_definitions"):
                defs[typ] = (enc, text)
        topics = []
        for tid, name, typ in con.execute("SELECT id, name, type FROM topics ORDER BY id"):
            enc, text = defs.get(typ, ("", ""))
            topics.append(Db3Topic(int(tid), name, typ, enc, text))
        return int(root), int(count), topics
    finally:
        con.close()


def read_db3_payloads(path: Path) -> tuple[dict[str, tuple[Payloads, np.ndarray]],
                                           list[Db3Topic]] | None:
    """(topic -> (payloads, receive time ns) sorted by time, topics), or None when the file
    is not a rosbag2 sqlite3 file (the caller then asks rosbags). The messages come from
    the compiled walk of the file, or from the sqlite3 module (:func:`read_db3_rows`) when
    a write-ahead log or hot journal lies beside the file or the walk does not find what
    sqlite counts."""
    try:
        got = _tables(path)
    except sqlite3.Error:
        return None
    if got is None:
        return None
    root, count, topics = got
    pays = _walk_file(path, root, count, topics)
    if pays is None:
        rows = read_db3_rows([path])
        empty = (concat_payloads([]), np.zeros(0, np.int64))
        pays = {t.name: rows.get(t.name, empty) for t in topics}
    return pays, topics


def _walk_file(path: Path, root: int, count: int, topics: list[Db3Topic]
               ) -> dict[str, tuple[Payloads, np.ndarray]] | None:
    """The messages by the compiled walk; None where it must not or cannot serve."""
    for side in ("-wal", "-journal"):
        extra = path.with_name(path.name + side)
        if extra.exists() and extra.stat().st_size > 0:
            return None
    raw = map_file(path)
    if raw[:16] != _MAGIC or len(raw) < 100:
        return None
    page_size = int.from_bytes(raw[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    usable = page_size - raw[20]
    if page_size < 512 or len(raw) % page_size:
        return None
    npages = len(raw) // page_size
    arr = readonly(np.frombuffer(raw, np.uint8))
    z = np.zeros(0, np.int64)
    tid, ts, q, n = (np.empty(count, np.int64) for _ in range(4))
    ovf = np.empty((count, 4), np.int64)
    m, k, status = _walk(arr, page_size, usable, root, npages, True, tid, ts, q, n, ovf)
    if status != _OK or m != count:
        return None
    ovf = ovf[:k]
    bufs = [arr]
    if k:
        dest = np.zeros(k, np.int64)
        np.cumsum(ovf[:-1, 2], out=dest[1:])
        out = np.empty(int(ovf[:, 2].sum()), np.uint8)
        if not _overflow(arr, page_size, usable, npages, ovf, dest, out):
            return None
        bufs = [np.concatenate([arr, out])]
        sel = q < 0
        j = -1 - q[sel]
        q[sel] = arr.shape[0] + dest[j] + ovf[j, 3]
    walk = Walk((tid, ts, q, n, z, z, z), m, 0)
    return grouped_messages(bufs, [(0, walk)], {t.id: t.name for t in topics})

"""Compiled (numba) kernels of the bag readers: record walks of MCAP and ROS 1 buffers
(one pass over a whole file or decompressed chunk, whatever the records' sizes and the
topics' interleaving) and the byte gather of the bulk decoder (:func:`gather_rows`).

Each walk steps from record to record by the length each record declares and writes, for
every message record, its channel / connection id, its log (receive) time in ns, and the
start and length of its payload in the buffer; the few records Python must read itself
(schemas, channels, connections, chunks) are listed by opcode, start and length. A walk
runs twice: once counting (``fill=False``) so that the outputs are allocated to size,
once writing them.

Status codes (the walk stops at the record ``stop``): :data:`WALK_OK` (ran to the end),
:data:`WALK_END` (an MCAP Data End or Footer record at top level), :data:`WALK_CUT_HEADER`
(a record header runs past the end), :data:`WALK_CUT` (a record's content runs past the
end), :data:`WALK_BAD` (a message record too short for its fixed fields).

MCAP: https://mcap.dev/spec (record = opcode u8, length u64, content; Message =
channel_id u16, sequence u32, log_time u64, publish_time u64, data). ROS 1:
http://wiki.ros.org/Bags/Format/2.0 (record = u32 header_len, fields ``u32 len, name=value``,
u32 data_len, data; message data: op 0x02 with ``conn`` u32 and ``time`` u32 sec + u32 nsec).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import B1, B1_1D, I8, I8_1D, I8_2D, U1_1D_RO, U1_2D, kernel

__all__ = [
    "WALK_OK",
    "WALK_END",
    "WALK_CUT_HEADER",
    "WALK_CUT",
    "WALK_BAD",
    "Walk",
    "walk_mcap",
    "walk_ros1",
    "gather_rows",
    "gather_fields",
    "readonly",
]

WALK_OK, WALK_END, WALK_CUT_HEADER, WALK_CUT, WALK_BAD = 0, 1, 2, 3, 4

_MCAP_KEEP = np.zeros(256, np.bool_)
for _op in (0x03, 0x04, 0x06):  # schema, channel, chunk
    _MCAP_KEEP[_op] = True
_ROS1_KEEP = np.zeros(256, np.bool_)
for _op in (0x05, 0x07):  # chunk, connection
    _ROS1_KEEP[_op] = True


@njit(cache=True, inline="always")
def _u32(buf, p):  # pragma: no cover - compiled
    return (np.int64(buf[p]) | (np.int64(buf[p + 1]) << 8) | (np.int64(buf[p + 2]) << 16)
            | (np.int64(buf[p + 3]) << 24))


@njit(cache=True, inline="always")
def _u64(buf, p):  # pragma: no cover - compiled
    """Little-endian u64 as int64 (lengths and ns times of real files stay below 2**63)."""
    return _u32(buf, p) | (_u32(buf, p + 4) << 32)


@kernel(U1_1D_RO, I8, I8, B1, B1_1D, B1, *([I8_1D] * 7))
def _mcap(buf, start, end, top, keep, fill, ch, t, q, n, oop, opos, olen):  # pragma: no cover
    m = 0
    k = 0
    p = start
    while p < end:
        if p + 9 > end:
            return m, k, p, WALK_CUT_HEADER
        op = buf[p]
        ln = _u64(buf, p + 1)
        if ln < 0 or ln > end - p - 9:
            return m, k, p, WALK_CUT
        if op == 0x05:
            if ln < 22:
                return m, k, p, WALK_BAD
            if fill:
                c0 = p + 9
                ch[m] = np.int64(buf[c0]) | (np.int64(buf[c0 + 1]) << 8)
                t[m] = _u64(buf, c0 + 6)
                q[m] = c0 + 22
                n[m] = ln - 22
            m += 1
        elif top and (op == 0x0F or op == 0x02):  # Data End, Footer: the data section ends
            return m, k, p, WALK_END
        elif keep[op]:
            if fill:
                oop[k] = op
                opos[k] = p
                olen[k] = ln
            k += 1
        p += 9 + ln
    return m, k, p, WALK_OK


@kernel(U1_1D_RO, I8, I8, B1_1D, B1, *([I8_1D] * 7))
def _ros1(buf, start, end, keep, fill, ch, t, q, n, oop, opos, olen):  # pragma: no cover
    m = 0
    k = 0
    p = start
    while p < end:
        if p + 4 > end:
            return m, k, p, WALK_CUT_HEADER
        hl = _u32(buf, p)
        if p + 8 + hl > end:
            return m, k, p, WALK_CUT_HEADER
        dl = _u32(buf, p + 4 + hl)
        d0 = p + 8 + hl
        # the header's fields: op, and for message data conn and time
        op = -1
        conn = -1
        tpos = -1
        i = p + 4
        h1 = p + 4 + hl
        while i + 4 <= h1:
            fl = _u32(buf, i)
            i += 4
            if fl > h1 - i:
                break
            if fl == 4 and buf[i] == 111 and buf[i + 1] == 112 and buf[i + 2] == 61:  # op=
                op = np.int64(buf[i + 3])
            elif fl == 9 and buf[i] == 99 and buf[i + 1] == 111 and buf[i + 2] == 110 \
                    and buf[i + 3] == 110 and buf[i + 4] == 61:  # conn=
                conn = _u32(buf, i + 5)
            elif fl == 13 and buf[i] == 116 and buf[i + 1] == 105 and buf[i + 2] == 109 \
                    and buf[i + 3] == 101 and buf[i + 4] == 61:  # time=
                tpos = i + 5
            i += fl
        if d0 + dl > end:
            if fill:  # the cut record itself, for the caller (a cut chunk's records stand)
                oop[k] = op
                opos[k] = p
                olen[k] = dl
            return m, k, p, WALK_CUT
        if op == 2 and conn >= 0 and tpos >= 0:
            if fill:
                ch[m] = conn
                t[m] = _u32(buf, tpos) * 1_000_000_000 + _u32(buf, tpos + 4)
                q[m] = d0
                n[m] = dl
            m += 1
        elif op >= 0 and keep[op]:
            if fill:
                oop[k] = op
                opos[k] = p
                olen[k] = dl
            k += 1
        p = d0 + dl
    return m, k, p, WALK_OK


class Walk:
    """What one walk found: message arrays (channel / connection id, log time ns, payload
    start and length, all (M,) int64) and the other records kept (opcode, start of the
    record, declared length: (K,) int64); ``stop`` and ``status`` as in the module doc."""

    __slots__ = ("ch", "t", "q", "n", "op", "pos", "length", "stop", "status")

    def __init__(self, arrays: tuple[np.ndarray, ...], stop: int, status: int) -> None:
        self.ch, self.t, self.q, self.n, self.op, self.pos, self.length = arrays
        self.stop = stop
        self.status = status

    def head(self, m: int) -> Walk:
        """The first ``m`` messages only (the other records as they are)."""
        return Walk((self.ch[:m], self.t[:m], self.q[:m], self.n[:m], self.op, self.pos,
                     self.length), self.stop, self.status)


def _run(kernel, buf: np.ndarray, *args) -> Walk:
    z = np.zeros(0, np.int64)
    zo = np.zeros(1, np.int64)
    m, k, _, status = kernel(buf, *args, False, z, z, z, z, zo, zo, zo)
    k1 = k + 1  # room for the cut record of a ROS 1 walk
    arrays = tuple(np.empty(m, np.int64) for _ in range(4)) + tuple(
        np.empty(k1, np.int64) for _ in range(3))
    m, k, stop, status = kernel(buf, *args, True, *arrays)
    if status == WALK_CUT and kernel is _ros1:
        k += 1
    return Walk(arrays[:4] + tuple(a[:k] for a in arrays[4:]), int(stop), int(status))


def walk_mcap(buf: np.ndarray, start: int, end: int, top: bool) -> Walk:
    """The records of ``buf[start:end]`` (uint8) of an MCAP file (``top``: the file's data
    section, which ends at Data End) or of a decompressed chunk (``top`` False)."""
    return _run(_mcap, readonly(buf), np.int64(start), np.int64(end), bool(top), _MCAP_KEEP)


def walk_ros1(buf: np.ndarray, start: int, end: int) -> Walk:
    """The records of ``buf[start:end]`` (uint8) of a ROS 1 bag or decompressed chunk; a
    record cut by the end is the last of the kept records (with status WALK_CUT)."""
    return _run(_ros1, readonly(buf), np.int64(start), np.int64(end), _ROS1_KEEP)


@kernel(U1_1D_RO, I8_1D, U1_2D)
def gather_rows(buf, pos, out):  # pragma: no cover - compiled
    """``out[i, :] = buf[pos[i] : pos[i] + out.shape[1]]`` for every i (bounds checked by
    the caller); ``buf`` read-only (:func:`readonly`) so that one specialisation serves."""
    w = out.shape[1]
    for i in range(pos.shape[0]):
        p = pos[i]
        for k in range(w):
            out[i, k] = buf[p + k]


@kernel(U1_1D_RO, I8_1D, I8_1D, I8_1D, I8_2D, I8_1D, I8_1D, U1_2D)
def gather_fields(buf, base, relc, reli, rels, widths, offs, out):  # pragma: no cover
    """For every message i and field j: ``widths[j]`` bytes from ``buf[base[i] + rel]``
    (``rel`` = ``relc[j]``, or ``rels[reli[j], i]`` when ``reli[j] >= 0``: a position that
    differs between messages) to ``out[i, offs[j]:]``; bounds checked by the caller. One
    pass in message order, so each message's bytes are fetched from memory once."""
    nf = relc.shape[0]
    for i in range(base.shape[0]):
        b = base[i]
        for j in range(nf):
            r = relc[j] if reli[j] < 0 else rels[reli[j], i]
            p = b + r
            o = offs[j]
            for k in range(widths[j]):
                out[i, o + k] = buf[p + k]


def readonly(buf: np.ndarray) -> np.ndarray:
    """A read-only view of a uint8 buffer (no copy): file bytes, decompressed chunks and
    joined buffers then share one compiled specialisation of the kernels."""
    if not buf.flags.writeable:
        return buf
    v = buf.view()
    v.flags.writeable = False
    return v

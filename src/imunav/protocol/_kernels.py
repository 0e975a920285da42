"""Compiled (numba) kernels for the block parsers: one pass over a joined byte buffer.

The semantics are exactly those of the per-line parsers in :mod:`imunav.protocol.vn100`
(which the tests use as the oracle):

1. strip ASCII whitespace at both ends of the line;
2. the sentence starts at the line's last ``$`` (garbage before it is skipped);
3. its header must be ``$<HEADER>,``;
4. the checksum follows the sentence's last ``*``: two hex digits (XOR), four (CRC-16),
   or ``XX``/``XXXX`` (none, if allowed);
5. the payload between ``$`` and ``*`` has exactly ``nfields`` comma-separated fields,
   each ``[+-]?digits[.digits]([eE][+-]?digits)?`` (at least one digit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import B1, F8_1D, F8_2D, I1_1D, I2_1D, I2_2D, I8, I8_1D, I8_2D, U1_1D_RO, U1_2D, kernel
from ._sentence import _CRC_TABLE

__all__ = [
    "ST_OK",
    "ST_EMPTY",
    "ST_NOT_SENTENCE",
    "ST_NO_CHECKSUM",
    "ST_CHECKSUM",
    "ST_FIELDS",
    "ST_NUMBER",
    "STATUS_NAMES",
    "parse_block",
    "parse_text",
    "line_bounds",
    "CRC_TABLE",
    "POW10",
    "nmea_fields",
    "KIND_OTHER",
    "KIND_GGA",
    "KIND_RMC",
    "KIND_VTG",
    "CHAR_TEXT",
]

ST_OK = 0
ST_EMPTY = 1
ST_NOT_SENTENCE = 2
ST_NO_CHECKSUM = 3
ST_CHECKSUM = 4
ST_FIELDS = 5
ST_NUMBER = 6
STATUS_NAMES = ("ok", "empty", "not_sentence", "no_checksum", "checksum", "fields", "number")


CRC_TABLE = _CRC_TABLE.astype(np.int64)
"""The CRC-16/CCITT table of :mod:`._sentence`, as int64 for the kernels."""

POW10 = np.array([10.0**k for k in range(23)])


@njit(cache=True, inline="always")
def _scan_sentence(buf, s, e):  # pragma: no cover - compiled
    """One forward pass over ``buf[s:e]``: (index of the last '$' or -1, index of the
    last '*' after it or -1, XOR of the bytes between them). Inlined into each kernel:
    the per-line parsers and the NMEA field splitter share this scan, not a copy."""
    d = -1
    star = -1
    run = 0
    xor_star = 0
    for k in range(s, e):
        c = buf[k]
        if c == 36:
            d = k
            star = -1
            run = 0
        elif c == 42:
            star = k
            xor_star = run
            run ^= c
        else:
            run ^= c
    return d, star, xor_star


@njit(cache=True, inline="always")
def _is_space(c: int) -> bool:
    return c == 32 or (9 <= c <= 13)


@njit(cache=True, inline="always")
def _hexval(c: int) -> int:
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


@kernel(U1_1D_RO, I8, I8, F8_1D)
def _parse_number(buf, a, b, pow10):  # pragma: no cover - compiled
    """(ok, value) of buf[a:b] per the grammar of the module docstring."""
    i = a
    neg = False
    if i < b and (buf[i] == 43 or buf[i] == 45):
        neg = buf[i] == 45
        i += 1
    mant = 0.0
    ndig = 0
    frac = 0
    while i < b and 48 <= buf[i] <= 57:
        mant = mant * 10.0 + (buf[i] - 48)
        ndig += 1
        i += 1
    if i < b and buf[i] == 46:
        i += 1
        while i < b and 48 <= buf[i] <= 57:
            mant = mant * 10.0 + (buf[i] - 48)
            ndig += 1
            frac += 1
            i += 1
    if ndig == 0:
        return False, 0.0
    exp = 0
    if i < b and (buf[i] == 101 or buf[i] == 69):
        i += 1
        eneg = False
        if i < b and (buf[i] == 43 or buf[i] == 45):
            eneg = buf[i] == 45
            i += 1
        nd = 0
        while i < b and 48 <= buf[i] <= 57:
            exp = exp * 10 + (buf[i] - 48)
            nd += 1
            i += 1
        if nd == 0:
            return False, 0.0
        if eneg:
            exp = -exp
    if i != b:
        return False, 0.0
    if ndig > 15:  # beyond exact float64 integers: rare; slower but correct enough
        value = mant * 10.0 ** (exp - frac)
    else:
        e10 = exp - frac
        if e10 >= 0:
            value = mant * pow10[e10] if e10 < 23 else mant * 10.0**e10
        else:
            value = mant / pow10[-e10] if -e10 < 23 else mant / 10.0 ** (-e10)
    return True, -value if neg else value


@kernel(U1_1D_RO, I8, I8, I8, I8, F8_2D, F8_1D, F8_1D, U1_2D, I8_2D, I8_1D, I8_1D)
def _fast_line(buf, s, e, li, nfields, out, pow10, scale, tpl_ok, fdig, fsign,
               fdec):  # pragma: no cover - compiled
    """Status of the line ``buf[s:e]`` (already stripped) by the fixed-width template,
    or -1 when it does not match the template (then the generic path decides)."""
    tpl_len = tpl_ok.shape[0]
    if tpl_len == 0 or e - s != tpl_len:
        return -1
    for k in range(tpl_len):
        if tpl_ok[k, buf[s + k]] == 0:
            return -1
    star = s + tpl_len - 3
    x = 0
    for k in range(s + 1, star):
        x ^= buf[k]
    if _hexval(buf[star + 1]) * 16 + _hexval(buf[star + 2]) != x:
        for j in range(nfields):
            out[li, j] = np.nan
        return ST_CHECKSUM
    for j in range(nfields):
        v = 0
        for q in range(fdig.shape[1]):
            p = fdig[j, q]
            if p < 0:
                break
            v = v * 10 + (buf[s + p] - 48)
        val = v / pow10[fdec[j]]
        if buf[s + fsign[j]] == 45:
            val = -val
        out[li, j] = val * scale[j]
    return ST_OK


@kernel(U1_1D_RO, I8, I8, I8, U1_1D_RO, I8, B1, F8_2D, I8_1D, F8_1D, F8_1D)
def _generic_line(buf, s, e, li, header, nfields, allow_none, out, crc_table, pow10,
                  scale):  # pragma: no cover - compiled
    """Status of the line ``buf[s:e]`` (already stripped, not empty); values into
    ``out[li]`` (NaN unless the status is ST_OK)."""
    nh = header.shape[0]
    for j in range(nfields):
        out[li, j] = np.nan
    d, star, xor_star = _scan_sentence(buf, s, e)
    if d < 0 or e - d < nh + 2:
        return ST_NOT_SENTENCE
    for k in range(nh):
        if buf[d + 1 + k] != header[k]:
            return ST_NOT_SENTENCE
    if buf[d + 1 + nh] != 44:
        return ST_NOT_SENTENCE
    if star < 0:
        return ST_NO_CHECKSUM
    nd = e - star - 1
    if nd != 2 and nd != 4:
        return ST_CHECKSUM
    allx = True
    want = 0
    badhex = False
    for k in range(nd):
        c = buf[star + 1 + k]
        if c != 88 and c != 120:
            allx = False
        v = _hexval(c)
        if v < 0:
            badhex = True
        want = want * 16 + max(v, 0)
    if allx:
        if not allow_none:
            return ST_CHECKSUM
    elif badhex:
        return ST_CHECKSUM
    else:
        if nd == 2:
            got = xor_star
        else:
            got = 0
            for k in range(d + 1, star):
                got = ((got << 8) & 0xFFFF) ^ crc_table[((got >> 8) ^ buf[k]) & 0xFF]
        if got != want:
            return ST_CHECKSUM
    # fields
    nf = 0
    k = d + 2 + nh
    st = ST_OK
    while True:
        j = k
        while j < star and buf[j] != 44:
            j += 1
        if nf >= nfields:
            st = ST_FIELDS
            break
        ok, v = _parse_number(buf, k, j, pow10)
        if not ok:
            st = ST_NUMBER  # a field-count error wins: count the remaining fields
            cnt = nf + 1
            jj = j
            while jj < star:
                if buf[jj] == 44:
                    cnt += 1
                jj += 1
            if cnt != nfields:
                st = ST_FIELDS
            break
        out[li, nf] = v * scale[nf]
        nf += 1
        if j >= star:
            break
        k = j + 1
    if st == ST_OK and nf != nfields:
        st = ST_FIELDS
    if st != ST_OK:
        for jj in range(nfields):
            out[li, jj] = np.nan
    return st


@kernel(U1_1D_RO, I8, I8, I8, U1_1D_RO, I8, B1, F8_2D, I8_1D, F8_1D, F8_1D, U1_2D, I8_2D, I8_1D, I8_1D)
def _one_line(buf, s, e, li, header, nfields, allow_none, out, crc_table, pow10, scale,
              tpl_ok, fdig, fsign, fdec):  # pragma: no cover - compiled
    while s < e and _is_space(buf[s]):
        s += 1
    while e > s and _is_space(buf[e - 1]):
        e -= 1
    if s == e:
        for j in range(nfields):
            out[li, j] = np.nan
        return ST_EMPTY
    st = _fast_line(buf, s, e, li, nfields, out, pow10, scale, tpl_ok, fdig, fsign, fdec)
    if st >= 0:
        return st
    return _generic_line(buf, s, e, li, header, nfields, allow_none, out, crc_table, pow10,
                         scale)


@kernel(U1_1D_RO, I8_1D, I8_1D, U1_1D_RO, I8, B1, F8_2D, I1_1D, I8_1D, F8_1D, F8_1D, U1_2D, I8_2D, I8_1D, I8_1D)
def parse_block(buf, starts, ends, header, nfields, allow_none, out, status, crc_table,
                pow10, scale, tpl_ok, fdig, fsign, fdec):  # pragma: no cover - compiled
    """Parse every line ``buf[starts[i]:ends[i]]``; values times ``scale`` into
    ``out[i, :nfields]`` (NaN for bad lines), status code into ``status[i]``.

    Lines of exactly the fixed-width template (``tpl_ok``: (L, 256) allowed bytes per
    position; ``fdig`` digit positions per field, -1 padded; ``fsign`` sign positions;
    ``fdec`` decimals) take a fast path with the same result; ``tpl_ok`` with L = 0
    disables it.
    """
    for li in range(starts.shape[0]):
        status[li] = _one_line(buf, starts[li], ends[li], li, header, nfields, allow_none,
                               out, crc_table, pow10, scale, tpl_ok, fdig, fsign, fdec)


@njit(cache=True)
def parse_text(buf, header, nfields, allow_none, out, status, crc_table, pow10, scale,
               tpl_ok, fdig, fsign, fdec):  # pragma: no cover - compiled
    """As :func:`parse_block` on the LF-separated lines of ``buf`` (``out`` and ``status``
    sized to the number of lines), finding the line ends on the way: a line of the
    template's length followed by CR LF or LF is taken without scanning for the LF."""
    size = buf.shape[0]
    tl = tpl_ok.shape[0]
    pos = 0
    li = 0
    n = status.shape[0]
    while li < n:
        st = -1
        nxt = -1
        if tl > 0 and pos + tl <= size:
            q = pos + tl
            if q == size:
                nxt = size
            elif buf[q] == 10:
                nxt = q + 1
            elif buf[q] == 13 and (q + 1 == size or buf[q + 1] == 10):
                nxt = q + 2
            if nxt >= 0:
                st = _fast_line(buf, pos, q, li, nfields, out, pow10, scale, tpl_ok, fdig,
                                fsign, fdec)
        if st < 0:
            e = pos
            while e < size and buf[e] != 10:
                e += 1
            st = _one_line(buf, pos, e, li, header, nfields, allow_none, out, crc_table,
                           pow10, scale, tpl_ok, fdig, fsign, fdec)
            nxt = e + 1
        status[li] = st
        li += 1
        pos = nxt


@njit(cache=True)
def line_bounds(buf):  # pragma: no cover - compiled
    """(starts, ends) of the lines of ``buf`` split at LF (a trailing LF adds no line)."""
    n = 0
    for i in range(buf.shape[0]):
        if buf[i] == 10:
            n += 1
    if buf.shape[0] and buf[buf.shape[0] - 1] != 10:
        n += 1
    starts = np.empty(n, dtype=np.int64)
    ends = np.empty(n, dtype=np.int64)
    li = 0
    s = 0
    for i in range(buf.shape[0]):
        if buf[i] == 10:
            starts[li] = s
            ends[li] = i
            li += 1
            s = i + 1
    if li < n:
        starts[li] = s
        ends[li] = buf.shape[0]
    return starts, ends


KIND_OTHER = 0
KIND_GGA = 1
KIND_RMC = 2
KIND_VTG = 3
CHAR_TEXT = -2
"""``chars`` marker of a field that is neither a number, empty, nor a single character."""


@kernel(U1_1D_RO, I8_1D, I8_1D, B1, F8_2D, I2_2D, I2_1D, I1_1D, I1_1D, F8_1D)
def nmea_fields(buf, starts, ends, allow_none, vals, chars, nfields, kind, status,
                pow10):  # pragma: no cover - compiled
    """Checksum and split NMEA sentences: per line the numeric value of each field
    (``vals``, NaN when empty or not a number), the character of single-character fields
    (``chars``, -1 otherwise, ``CHAR_TEXT`` for longer text), the field count, the kind
    (GGA, RMC, VTG or other) and a status (ST_FIELDS when there are more fields than
    ``vals`` has columns). Same line rules as :func:`parse_block` (last ``$``, last ``*``,
    two hex digits, ``XX`` when allowed)."""
    maxf = vals.shape[1]
    for li in range(starts.shape[0]):
        s = starts[li]
        e = ends[li]
        while s < e and _is_space(buf[s]):
            s += 1
        while e > s and _is_space(buf[e - 1]):
            e -= 1
        if s == e:
            status[li] = ST_EMPTY
            continue
        d, star, xor_star = _scan_sentence(buf, s, e)
        if d < 0:
            status[li] = ST_NOT_SENTENCE
            continue
        if star < 0:
            status[li] = ST_NO_CHECKSUM
            continue
        if e - star - 1 != 2:
            status[li] = ST_CHECKSUM
            continue
        c1 = buf[star + 1]
        c2 = buf[star + 2]
        if (c1 == 88 or c1 == 120) and (c2 == 88 or c2 == 120):
            if not allow_none:
                status[li] = ST_CHECKSUM
                continue
        else:
            h1 = _hexval(c1)
            h2 = _hexval(c2)
            if h1 < 0 or h2 < 0 or (h1 * 16 + h2) != xor_star:
                status[li] = ST_CHECKSUM
                continue
        # header: the sentence kind from its last three letters (5-letter headers only)
        k = d + 1
        while k < star and buf[k] != 44:
            k += 1
        kd = KIND_OTHER
        if k - d - 1 == 5:
            a, b, c = buf[d + 3], buf[d + 4], buf[d + 5]
            if a == 71 and b == 71 and c == 65:
                kd = KIND_GGA
            elif a == 82 and b == 77 and c == 67:
                kd = KIND_RMC
            elif a == 86 and b == 84 and c == 71:
                kd = KIND_VTG
        kind[li] = kd
        nf = 0
        st = ST_OK
        if k < star:  # there are fields after the header
            f0 = k + 1
            while True:
                j = f0
                while j < star and buf[j] != 44:
                    j += 1
                if nf >= maxf:
                    st = ST_FIELDS
                    break
                if j == f0:
                    vals[li, nf] = np.nan
                    chars[li, nf] = -1
                else:
                    ok, v = _parse_number(buf, f0, j, pow10)
                    if ok:
                        vals[li, nf] = v
                        chars[li, nf] = -1
                    else:
                        vals[li, nf] = np.nan
                        chars[li, nf] = buf[f0] if j - f0 == 1 else CHAR_TEXT
                nf += 1
                if j >= star:
                    break
                f0 = j + 1
        nfields[li] = nf
        status[li] = st

"""Fixed-decimal text of float columns (CSV tables) with whole-array numpy.

:func:`fixed_table` writes rows of ``%.Nf`` numbers, byte for byte what Python's
``"%.4f" % x`` gives (correctly rounded from the exact binary value, ties to even, the
sign of a negative number that rounds to zero kept: ``-0.0000``), without formatting
one number at a time: a one-hour 40 Hz drive writes about a million numbers into its
CSVs, which cost 1.2-1.5 s of CPU through one ``%`` format over the whole table (0.1 s
here). Neither ``numpy.savetxt`` nor ``pandas.to_csv`` helps: both format every value
in Python; Arrow's CSV writer is fast but prints the shortest round-trip digits, not a
fixed number of decimals.

How: ``x * 10^N`` is computed with its exact rounding error (Dekker's product, exact in
IEEE double arithmetic: no fused multiply-add in numpy's separate ufunc calls), rounded to
the nearest integer with ties to even on the exact value, and its digits are written into
a byte matrix (one row per table row, fields right-aligned, unused bytes zero) from which
the zero bytes are dropped. Cells whose scaled value reaches 2^52 (where an integer no
longer has a fraction to round) or that are infinite go through ``%`` formatting instead,
the whole table with them (never met in the analysis outputs: UNIX stamps with 6 decimals
are ~1.7e15). NaN is written as ``nan`` (Python's spelling) or the text given.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["fixed_table", "percent_table"]

_LIMIT = 2.0**52
"""Scaled values at or above this have no fraction left to round (ulp >= 1)."""
_SPLIT = 134217729.0
"""2^27 + 1: Dekker's splitting constant for IEEE doubles."""
_POW10 = 10 ** np.arange(1, 19, dtype=np.int64)


def _split(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = _SPLIT * a
    hi = c - (c - a)
    return hi, a - hi


def _scaled_round(x: np.ndarray, decimals: int) -> np.ndarray:
    """(N,) int64: ``x * 10**decimals`` rounded to the nearest integer, ties to even, on
    the exact value of the product (``|x| * 10**decimals < 2**52``, finite)."""
    b = float(10**decimals)
    p = x * b
    n = np.rint(p)
    # r = p - n is exact, |r| <= 1/2 and a multiple of ulp(p); the exact product is
    # p + err with |err| <= ulp(p)/2, so only |r| == 1/2 needs err (its sign): there
    # p's own tie-to-even may be on the wrong side of the exact value
    half = np.flatnonzero(np.abs(p - n) == 0.5)
    if half.size:
        xh, ph = x[half], p[half]
        ah, al = _split(xh)
        bh, bl = _split(np.asarray(b))
        err = ((ah * bh - ph) + ah * bl + al * bh) + al * bl  # ph + err == xh * b exactly
        r = ph - n[half]
        n[half] += ((r == 0.5) & (err > 0)).astype(float) - ((r == -0.5) & (err < 0))
    return n.astype(np.int64)


def _table(pad: str) -> np.ndarray:
    """(10000,) uint32: the four digit bytes of 0..9999 in one word each (one lookup
    writes four digits), zero-padded (``pad='0'``) or with zero bytes for the leading
    zeros (``pad=' '``; 0 keeps its one digit)."""
    text = "".join(f"{i:{pad}>4d}" for i in range(10_000)).encode("ascii")
    return np.frombuffer(text.replace(b" ", b"\0"), np.uint8).view(np.uint32).copy()


_WORD = _table("0")
_WORD_NZ = _table(" ")
_BYTE_SHIFT = (0, 8, 16, 24) if np.little_endian else (24, 16, 8, 0)
"""Bit shift of byte 0..3 of a uint32 word in memory order."""


def _word_bytes(byte_values: dict[int, int]) -> np.uint32:
    """A uint32 whose memory bytes are ``byte_values`` {position 0..3: value}, 0 elsewhere."""
    return np.uint32(sum(v << _BYTE_SHIFT[b] for b, v in byte_values.items()))


def _int_words(ip: np.ndarray, groups: int) -> np.ndarray:
    """(N, groups) uint32: ``ip`` (N,) int64 >= 0 as right-aligned digits without leading
    zeros (those bytes zero)."""
    out = np.empty((ip.shape[0], groups), np.uint32)
    q = ip
    for g in range(groups):
        low = q % 10_000
        high = q // 10_000
        w = np.where(high > 0, _WORD[low], _WORD_NZ[low])
        if g:
            w[q == 0] = 0
        out[:, groups - 1 - g] = w
        q = high
    return out


def _frac_words(fp: np.ndarray, decimals: int) -> np.ndarray:
    """(N, G) uint32: ``'.'`` and the ``decimals`` zero-padded digits of ``fp`` (N,)
    right-aligned in G = ceil((decimals + 1) / 4) words, the bytes before ``'.'`` zero."""
    groups = -(-(decimals + 1) // 4)
    out = np.empty((fp.shape[0], groups), np.uint32)
    q = fp
    for g in range(groups - 1):
        out[:, groups - 1 - g] = _WORD[q % 10_000]
        q = q // 10_000
    r = decimals - 4 * (groups - 1)  # digits in the top word (0..3), after its '.'
    keep = _word_bytes({b: 0xFF for b in range(4 - r, 4)})
    dot = _word_bytes({3 - r: ord(".")})
    out[:, 0] = (_WORD[q] & keep) | dot if r else dot
    return out


def percent_table(columns: Sequence[np.ndarray], decimals: Sequence[int], *,
                  nan: str = "nan") -> bytes:
    """The same table through one ``%`` format over all of it (the general route: any
    value, C-level formatting of one number at a time)."""
    cols = [np.asarray(c, float) for c in columns]
    if not cols or cols[0].shape[0] == 0:
        return b""
    arr = np.column_stack(cols)
    line = ",".join(f"%.{d}f" for d in decimals) + "\n"
    text = (line * arr.shape[0]) % tuple(arr.ravel().tolist())
    if nan != "nan":  # Python spells NaN 'nan'; no number contains it
        text = text.replace("nan", nan)
    return text.encode("ascii")


def fixed_table(columns: Sequence[np.ndarray], decimals: Sequence[int], *,
                nan: str = "nan") -> bytes:
    """Rows ``x0,x1,...\\n`` of equally long float columns, column ``k`` written as
    ``"%.{decimals[k]}f" % x`` would write it (see the module docstring); NaN as ``nan``.
    ASCII bytes."""
    cols = [np.asarray(c, float) for c in columns]
    if len(cols) != len(decimals):
        raise ValueError(f"{len(cols)} columns but {len(decimals)} decimal counts")
    if not cols or cols[0].shape[0] == 0:
        return b""
    rows = cols[0].shape[0]
    if any(c.shape != (rows,) for c in cols):
        raise ValueError("the columns must be one-dimensional and equally long")
    nan_b = nan.encode("ascii")
    if b"\0" in nan_b or len(nan_b) > 4:
        raise ValueError(f"the NaN text must be at most 4 characters, got {nan!r}")
    decs = [int(d) for d in decimals]
    for c, d in zip(cols, decs, strict=True):
        if not 0 <= d <= 15:
            raise ValueError(f"decimals must be 0..15, got {d}")
        fin = c[np.isfinite(c)]
        if np.isinf(c).any() or (fin.size and float(np.abs(fin).max()) * 10.0**d >= _LIMIT):
            return percent_table(cols, decs, nan=nan)
    # one row of words per table row: per column [lead word: ',' of the column before
    # in its first byte, room for the '-'] [int words] [frac words]; then a '\n' word
    fields = []
    for c, d in zip(cols, decs, strict=True):
        finite = np.isfinite(c)
        mag = np.abs(_scaled_round(np.where(finite, c, 0.0), d))
        ip = mag // 10**d
        ndig = 1 + np.searchsorted(_POW10, ip, side="right")
        gi = -(-int(ndig.max()) // 4)
        fields.append((c, d, finite, mag, ip, ndig, gi))
    width = sum(1 + gi + (-(-(d + 1) // 4) if d else 0) for _, d, *_, gi in fields) + 1
    words = np.zeros((rows, width), np.uint32)
    sign_pos: list[np.ndarray] = []
    col = 0
    sep = _word_bytes({0: ord(",")})
    for k, (c, d, finite, mag, ip, ndig, gi) in enumerate(fields):
        int_start = col + 1
        words[:, int_start:int_start + gi] = _int_words(ip, gi)
        end = int_start + gi
        if d:
            gf = -(-(d + 1) // 4)
            words[:, end:end + gf] = _frac_words(mag - ip * 10**d, d)
            end += gf
        # the '-' goes right before the first digit (Python keeps it on a value that
        # rounds to zero: '-0.0000'), at the latest in the lead word's last byte
        neg = np.flatnonzero(np.signbit(c) & finite)
        sign_pos.append(neg * (4 * width) + 4 * (int_start + gi) - 1 - ndig[neg])
        bad = np.flatnonzero(~finite)
        if bad.size:
            words[bad, col:end] = 0
            if nan_b:
                words[bad, end - 1] = _word_bytes(
                    {4 - len(nan_b) + i: ch for i, ch in enumerate(nan_b)})
        if k:
            words[:, col] |= sep
        col = end
    words[:, col] = _word_bytes({0: ord("\n")})
    flat = words.view(np.uint8).reshape(-1)
    for pos in sign_pos:
        flat[pos] = ord("-")
    return flat[flat != 0].tobytes()

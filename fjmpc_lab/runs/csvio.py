"""CSV text of a float table, fast: what ``np.savetxt(fmt="%.10g", delimiter=",")`` writes.

A 20 s run at 1 kHz is 20 000 rows of 15 columns; formatting its 300 000 numbers one by
one with ``"%.10g" % x`` takes longer than simulating the run. Here the numbers are
formatted by numpy, all at once, into exactly the same text:

1. each finite x ≠ 0 is written x = ±D·10^(e−9) with D the integer of its p = 10
   significant digits, D = rint(|x|·10^(9−e)), the product (or the quotient by 10^(e−9))
   taken in floats: one rounding, as 10^k is exact for |k| ≤ 22, two beyond;
2. the digits of D come from a table of the 10⁵ five-digit strings; trailing zeros are
   dropped, and the decimal point or exponent is placed by the rules of ``%g``
   (fixed notation for −4 ≤ e < p, else d.ddde±XX);
3. the characters of every number go into fixed slots of one byte matrix (one row per
   slot, so that every write is contiguous; the point has a slot after each digit), NUL
   in the unused ones, which are deleted at the end; 2¹⁶ numbers at a time, so that the
   matrix stays in the cache.

A number whose rounding cannot be decided from the float product (its fraction within
1e−5 of one half, where the product's rounding error, below 3e−6 for D < 10¹⁰, could flip it), a
non-finite one, or one outside [1e−250, 1e250] is formatted by Python's ``%`` instead, so
the text equals ``"%.10g" % x`` for every value (``tests/test_simulate.py`` checks it).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

P = 10  #: significant digits, as in "%.10g"
_TABLE: np.ndarray | None = None  # (5, 10⁵): the ASCII digits of 00000 … 99999, one column each
_TRAILING: np.ndarray | None = None  # trailing zeros of each, 5 for 0
# 10^k for k = 9 − e, e in [−250, 250]: multiply by the exact power for k ≥ 0, divide for k < 0
_K = np.arange(9 + 250, 9 - 251, -1)  # k for e = −250 … 250
_MUL = np.array([float(10**k) if k >= 0 else 1.0 for k in _K.tolist()])  # int → float: correctly rounded
_DIV = np.array([float(10**-k) if k < 0 else 1.0 for k in _K.tolist()])


def _tables() -> tuple[np.ndarray, np.ndarray]:
    global _TABLE, _TRAILING
    if _TABLE is None or _TRAILING is None:
        digits = np.indices((10,) * 5, dtype=np.uint8).reshape(5, -1)  # column i: the digits of i
        _TABLE = digits + np.uint8(48)
        zeros = np.cumprod(digits[::-1] == 0, axis=0, dtype=np.int8)  # row k: the last k + 1 digits are 0
        _TRAILING = zeros.sum(axis=0, dtype=np.int8)
    return _TABLE, _TRAILING


_CHUNK = 1 << 16  # numbers formatted at once: the byte matrix (2 MB) stays in the cache


def format_rows(data: np.ndarray) -> bytes:
    """The rows of ``data`` (n × m floats) as CSV lines: "%.10g" values, commas between, a newline after each."""
    return b"".join(iter_lines(data))


def iter_lines(data: np.ndarray) -> Iterator[bytes]:
    """``format_rows`` of ``data`` in pieces of whole lines (about 2¹⁶ numbers each)."""
    x = np.ascontiguousarray(data, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"data must be a 2-d table, got shape {x.shape}")
    n, m = x.shape
    if x.size == 0:
        yield b"\n" * n
        return
    rows = max(1, _CHUNK // m)
    for i in range(0, n, rows):
        yield _format_block(x[i : i + rows])


def _format_block(x: np.ndarray) -> bytes:
    n, m = x.shape
    table, trailing = _tables()
    v = x.ravel()
    a = np.abs(v)
    ok = (a >= 1e-250) & (a <= 1e250)  # False for 0, NaN, inf and the extremes
    zero = a == 0.0
    a[~ok] = 1.0
    with np.errstate(divide="ignore"):
        e = np.floor(np.log10(a)).astype(np.int32)
    p = _scaled(a, e)
    off = np.flatnonzero((p < 1e9) | (p >= 1e10))  # log10 one off next to a power of ten
    if len(off):
        e[off] += np.where(p[off] < 1e9, -1, 1).astype(np.int32)
        p[off] = _scaled(a[off], e[off])
    d = np.rint(p)
    unsure = ok & (np.abs(np.abs(p - d) - 0.5) < 1e-5)
    up = np.flatnonzero(d >= 1e10)  # rounded up to the next power of ten
    d[up] = 1e9
    e[up] += 1
    d[zero] = 0.0
    e[zero] = 0
    hi = np.floor(d / 1e5)
    lo = (d - hi * 1e5).astype(np.int32)
    hi_i = hi.astype(np.int32)
    tz = trailing[lo]
    whole = np.flatnonzero(tz == 5)  # the last five digits are zeros
    tz[whole] += trailing[hi_i[whole]]
    keep = P - tz  # significant digits shown (int8)
    keep[zero] = 1
    fixed = (e >= -4) & (e < P)
    small = fixed & (e < 0)
    n_int = np.where(fixed, np.clip(e + 1, 0, P), 1).astype(np.int8)  # digits before the point
    shown = np.maximum(keep, n_int)  # digits written
    point_after = np.where((keep > n_int) & (n_int > 0), n_int, 0)  # the point follows digit n_int − 1
    neg = np.signbit(v)
    ex = np.flatnonzero(~fixed)
    lead = np.where(small, -e - 1, 0)  # zeros after "0." for −4 ≤ e ≤ −2
    fallback = np.flatnonzero(~(ok | zero) | unsure).tolist()
    # one row of bytes per slot that some number of the block uses, one column per number,
    # written row by row (contiguous); rows in the order their characters are printed
    slots: list[tuple[str, int]] = [("sign", 0)] if neg.any() else []
    if small.any():
        slots += [("0", 0), (".", 0)] + [("lead", s) for s in range(int(lead.max()))]
    has_point = np.bincount(point_after, minlength=P + 1) > 0
    for j in range(int(shown.max())):
        slots.append(("digit", j))
        if j < P - 1 and has_point[j + 1]:
            slots.append(("point", j + 1))
    if len(ex):
        ae = np.abs(e[ex])
        slots += [("e", 0), ("esign", 0)] + ([("e100", 0)] if ae.max() >= 100 else []) + [("e10", 0), ("e1", 0)]
    slots += [("pad", 0)] * max(0, 24 - len(slots) if fallback else 0) + [("sep", 0)]
    out = np.zeros((len(slots), v.size), np.uint8)
    for row, (kind, j) in zip(out, slots, strict=True):
        if kind == "digit":
            np.take(table[j % 5], hi_i if j < 5 else lo, out=row)
            if j >= 1:
                row *= shown > j  # NUL for the trailing zeros of the fraction
        elif kind == "point":
            np.copyto(row, 46, where=point_after == j)  # "."
        elif kind == "sign":
            np.copyto(row, 45, where=neg)  # "-"
        elif kind in ("0", "."):
            np.copyto(row, ord(kind), where=small)
        elif kind == "lead":
            np.copyto(row, 48, where=lead > j)
        elif kind == "e":
            row[ex] = 101
        elif kind == "esign":
            row[ex] = np.where(e[ex] < 0, 45, 43)  # "-", "+"
        elif kind == "e100":
            row[ex] = np.where(ae >= 100, 48 + ae // 100, 0)
        elif kind == "e10":
            row[ex] = 48 + (ae // 10) % 10
        elif kind == "e1":
            row[ex] = 48 + ae % 10
        elif kind == "sep":
            sep = row.reshape(n, m)
            sep[:, :-1] = 44  # ","
            sep[:, -1] = 10  # "\n" after the last column
    for i in fallback:
        text = format(float(v[i]), ".10g").encode()  # the same text as "%.10g" % x
        out[:-1, i] = 0
        out[: len(text), i] = np.frombuffer(text, np.uint8)
    return np.ascontiguousarray(out.T).tobytes().translate(None, b"\0")


def _scaled(a: np.ndarray, e: np.ndarray) -> np.ndarray:
    """|x|·10^(9−e), by the exact power: a product for e ≤ 9, a quotient above."""
    i = e + 250
    p = a * _MUL[i]
    above = np.flatnonzero(e > 9)
    if len(above):
        p[above] = a[above] / _DIV[i[above]]
    return p


def write_csv(path: str | Path, columns: tuple[str, ...], data: np.ndarray) -> Path:
    """Write ``data`` under a header line of ``columns``; the bytes np.savetxt writes with
    ``fmt="%.10g", delimiter=",", header=",".join(columns), comments=""``. Returns the path."""
    path = Path(path)
    with path.open("wb") as fh:
        fh.write(",".join(columns).encode() + b"\n")
        for lines in iter_lines(data):
            fh.write(lines)
    return path


__all__ = ["P", "format_rows", "iter_lines", "write_csv"]

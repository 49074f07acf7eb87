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
   in the unused ones, which are deleted at the end.

A number whose rounding cannot be decided from the float product (its fraction within
1e−5 of one half, where the product's rounding error, below 3e−6 for D < 10¹⁰, could flip it), a
non-finite one, or one outside [1e−250, 1e250] is formatted by Python's ``%`` instead, so
the text equals ``"%.10g" % x`` for every value (``tests/test_simulate.py`` checks it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

P = 10  #: significant digits, as in "%.10g"
# byte slots per number: sign; "0." and up to 3 zeros (−4 ≤ e < 0); the 10 digits with a
# slot for the point after each of the first 9; exponent "e±XXX"; separator
_SIGN, _SMALL, _DIGITS, _EXP, _SEP = 0, 1, 6, 25, 30
_W = 31
_J = np.arange(P, dtype=np.int8)[:, None]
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


def format_rows(data: np.ndarray) -> bytes:
    """The rows of ``data`` (n × m floats) as CSV lines: "%.10g" values, commas between, a newline after each."""
    x = np.ascontiguousarray(data, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"data must be a 2-d table, got shape {x.shape}")
    n, m = x.shape
    if x.size == 0:
        return b"\n" * n
    table, trailing = _tables()
    v = x.ravel()
    a = np.abs(v)
    ok = (a >= 1e-250) & (a <= 1e250)  # False for 0, NaN, inf and the extremes
    zero = a == 0.0
    a[~ok] = 1.0
    with np.errstate(divide="ignore"):
        e = np.floor(np.log10(a)).astype(np.int64)
    p = a * _MUL[e + 250] / _DIV[e + 250]
    off = np.flatnonzero((p < 1e9) | (p >= 1e10))  # log10 one off next to a power of ten
    if len(off):
        e[off] += np.where(p[off] < 1e9, -1, 1)
        p[off] = a[off] * _MUL[e[off] + 250] / _DIV[e[off] + 250]
    d = np.rint(p)
    unsure = ok & (np.abs(np.abs(p - d) - 0.5) < 1e-5)
    up = np.flatnonzero(d >= 1e10)  # rounded up to the next power of ten
    d[up] = 1e9
    e[up] += 1
    d[zero] = 0.0
    e[zero] = 0
    hi = np.floor(d / 1e5)
    lo = (d - hi * 1e5).astype(np.int64)
    hi_i = hi.astype(np.int64)
    # one row of bytes per slot and one column per number, written row by row (contiguous)
    out = np.zeros((_W, v.size), np.uint8)
    tz = trailing[lo]
    whole = np.flatnonzero(tz == 5)  # the last five digits are zeros
    tz[whole] += trailing[hi_i[whole]]
    keep = P - tz  # significant digits shown (int8)
    keep[zero] = 1
    fixed = (e >= -4) & (e < P)
    small = fixed & (e < 0)
    n_int = np.where(fixed, np.clip(e + 1, 0, P), 1).astype(np.int8)  # digits before the point
    out[_SIGN] = np.where(np.signbit(v), 45, 0)  # "-"
    digit_rows = out[_DIGITS : _DIGITS + 2 * P - 1 : 2]
    np.take(table, hi_i, axis=1, out=digit_rows[:5])
    np.take(table, lo, axis=1, out=digit_rows[5:])
    digit_rows *= _J < np.maximum(keep, n_int)  # NUL for the trailing zeros of the fraction
    point = np.flatnonzero((keep > n_int) & (n_int > 0))
    out[_DIGITS + 2 * n_int[point] - 1, point] = 46  # "." after the integer digits
    out[_SMALL, small] = 48  # "0."
    out[_SMALL + 1, small] = 46
    lead = -e - 1  # zeros after "0." for −4 ≤ e ≤ −2
    for s in range(3):
        out[_SMALL + 2 + s] = np.where(small & (lead > s), 48, 0)
    ex = np.flatnonzero(~fixed)
    if len(ex):
        ae = np.abs(e[ex])
        out[_EXP, ex] = 101  # "e"
        out[_EXP + 1, ex] = np.where(e[ex] < 0, 45, 43)  # "-", "+"
        out[_EXP + 2, ex] = np.where(ae >= 100, 48 + ae // 100, 0)
        out[_EXP + 3, ex] = 48 + (ae // 10) % 10
        out[_EXP + 4, ex] = 48 + ae % 10
    for i in np.flatnonzero(~(ok | zero) | unsure).tolist():
        text = format(float(v[i]), ".10g").encode()  # the same text as "%.10g" % x
        out[:_SEP, i] = 0
        out[: len(text), i] = np.frombuffer(text, np.uint8)
    sep = out[_SEP].reshape(n, m)
    sep[:, :-1] = 44  # ","
    sep[:, -1] = 10  # "\n" after the last column
    return np.ascontiguousarray(out.T).tobytes().translate(None, b"\0")


def write_csv(path: str | Path, columns: tuple[str, ...], data: np.ndarray) -> Path:
    """Write ``data`` under a header line of ``columns``; the bytes np.savetxt writes with
    ``fmt="%.10g", delimiter=",", header=",".join(columns), comments=""``. Returns the path."""
    path = Path(path)
    with path.open("wb") as fh:
        fh.write(",".join(columns).encode() + b"\n")
        fh.write(format_rows(data))
    return path


__all__ = ["P", "format_rows", "write_csv"]

"""Rows of float64 as CSV text, byte for byte what Python's ``'%.12g' % x`` gives, compiled.

:func:`format_rows` writes whole rows (``,`` between numbers, ``\\n`` after each row) into a
``uint8`` buffer. A number is scaled to twelve digits in double-double arithmetic (Dekker's exact
product, a 106-bit table of powers of ten), which knows the discarded part to within ~1e-19 of a
unit of the last digit. When that part lies within :data:`HALF_MARGIN` of a half, or the number is
outside the table's range (below 1e-269, above 1e291, subnormals included), the function does not
guess: it stops before that row, and :class:`RowWriter` lets Python format the row. So no digit
ever differs from Python's correctly rounded output. Python formats every exact tie (the part
after the 12th digit exactly one half) and, by construction, about two other numbers in a billion.
"""

from __future__ import annotations

import math
from typing import IO, Any, Callable, cast

import numpy as np
from numba import njit

SIGNIFICANT = 12  # the recorder's %.12g
#: Longest field: "-1.23456789012e-269" and a separator.
FIELD_BYTES = 20
#: How close to a half the discarded part may come before Python decides the rounding: the
#: double-double scaling is accurate to ~1e-19 of a unit, so this margin is generous by far.
HALF_MARGIN = 1e-9
_K_MIN, _K_MAX = -280, 280  # powers 10^k in the table: 10^k's low part stays a normal double
_SPLIT = 134217729.0  # 2^27 + 1, Dekker's splitter


def _ten_to(k: int) -> tuple[int, int]:
    """10^k as an exact ratio of integers."""
    return (10 ** k, 1) if k >= 0 else (1, 10 ** -k)


def _power_table() -> np.ndarray:
    """Rows (hi, lo, hi's high half, hi's low half) with hi + lo = 10^k to ~2^-107, k from _K_MIN."""
    table = np.empty((_K_MAX - _K_MIN + 1, 4))
    for i, k in enumerate(range(_K_MIN, _K_MAX + 1)):
        numerator, denominator = _ten_to(k)
        hi = numerator / denominator  # Python's integer division is correctly rounded
        p, q = hi.as_integer_ratio()
        lo = (numerator * q - p * denominator) / (denominator * q)  # the exact remainder, rounded
        t = _SPLIT * hi
        hi_high = t - (t - hi)
        table[i] = hi, lo, hi_high, hi - hi_high
    return table


_POWERS = _power_table()
#: 10^j as the nearest double, j from _DECADE_MIN: where a number's decimal exponent starts.
_DECADE_MIN = -330
_DECADES = np.array([numerator / denominator for numerator, denominator in map(_ten_to, range(_DECADE_MIN, 300))])
_U0, _U100, _U1E6, _U1E11, _U1E12 = np.uint64(0), np.uint64(100), np.uint64(10 ** 6), np.uint64(10 ** 11), np.uint64(10 ** 12)
_U52, _U2047 = np.uint64(52), np.uint64(2047)
_U10000 = np.uint64(10000)
UNDECIDED = -10000  # not a decimal exponent: Python decides
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode("ascii"), dtype=np.uint8).copy()
_LOG10_2 = 0.30102999566398120


def typed_njit(function: Callable) -> Callable:
    """``njit(cache=True, nogil=True)`` with the type the callers see (numba's decorator is untyped)."""
    return cast(Callable, njit(cache=True, nogil=True)(function))


def inlined_njit(function: Callable) -> Callable:
    """:func:`typed_njit`, inlined into its callers by numba itself: a call that passes an array
    otherwise costs a reference count increment and decrement (atomic) per number."""
    return cast(Callable, njit(cache=True, nogil=True, inline="always")(function))


@inlined_njit
def _scaled(ax, k):
    """(hi, lo): ax · 10^k as a double-double (Dekker's exact product of ax and 10^k's high part)."""
    row = k - _K_MIN
    p_hi, p_lo, ph, pl = _POWERS[row, 0], _POWERS[row, 1], _POWERS[row, 2], _POWERS[row, 3]
    product = ax * p_hi
    t = _SPLIT * ax
    ah = t - (t - ax)
    al = ax - ah
    error = ((ah * ph - product) + ah * pl + al * ph) + al * pl
    error += ax * p_lo
    hi = product + error
    lo = error - (hi - product)
    return hi, lo


@inlined_njit
def _put_six(out, pos, n):
    """``n`` (below 10^6, unsigned) as six digits: three pairs, each from its own division (no
    chain of dependent ones)."""
    high = n // _U10000
    middle = n // _U100
    a = np.int64(high) * 2
    b = np.int64(middle - high * _U100) * 2
    c = np.int64(n - middle * _U100) * 2
    out[pos], out[pos + 1] = _PAIRS[a], _PAIRS[a + 1]
    out[pos + 2], out[pos + 3] = _PAIRS[b], _PAIRS[b + 1]
    out[pos + 4], out[pos + 5] = _PAIRS[c], _PAIRS[c + 1]


@inlined_njit
def _decide(x, bits):
    """(n, e10): the twelve significant digits of ``|x|`` correctly rounded, as an integer, and
    its decimal exponent (``bits``: x's IEEE bits, whose exponent field starts the search); e10 is :data:`UNDECIDED` when Python must decide (and for 0, inf, NaN,
    which :func:`_put_decided` writes without it)."""
    ax = abs(x)
    if not (1e-269 <= ax < 1e291):
        return _U0, UNDECIDED
    # the decimal exponent from the binary one, then one comparison (a miss by one is caught below)
    e10 = int(math.floor((np.int64((bits >> _U52) & _U2047) - 1023) * _LOG10_2))  # ax is normal here
    if ax >= _DECADES[e10 + 1 - _DECADE_MIN]:
        e10 += 1
    hi, lo = _scaled(ax, SIGNIFICANT - 1 - e10)
    if hi < 1e11 or (hi == 1e11 and lo < 0.0):  # the estimate was one too high
        e10 -= 1
        hi, lo = _scaled(ax, SIGNIFICANT - 1 - e10)
    elif hi > 1e12 or (hi == 1e12 and lo >= 0.0):
        e10 += 1
        hi, lo = _scaled(ax, SIGNIFICANT - 1 - e10)
    if hi < 1e11 or hi >= 1e12 or (hi == 1e11 and lo < 0.0):
        return _U0, UNDECIDED
    whole = math.floor(hi)
    discarded = (hi - whole) + lo  # hi - whole is exact: hi < 2^40
    if abs(discarded - 0.5) < HALF_MARGIN:
        return _U0, UNDECIDED
    n = np.uint64(whole)
    if discarded > 0.5:
        n += np.uint64(1)
        if n == _U1E12:  # 999999999999.5 and up: one more digit before the point
            n = _U1E11
            e10 += 1
    return n, e10


@inlined_njit
def _put_decided(x, n, e10, out, pos):
    """``'%.12g' % x`` into ``out`` at ``pos``, given ``(n, e10) = _decide(x)``; the position
    after it, or -1 when Python must format it."""
    if x != x:
        out[pos], out[pos + 1], out[pos + 2] = 110, 97, 110  # nan
        return pos + 3
    if x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0):
        out[pos] = 45  # "-"
        pos += 1
    if x == 0.0:
        out[pos] = 48
        return pos + 1
    if x == math.inf or x == -math.inf:
        out[pos], out[pos + 1], out[pos + 2] = 105, 110, 102  # inf
        return pos + 3
    if e10 == UNDECIDED:
        return -1
    # Digits first one place to the right: the form then moves the leading ones left over it.
    upper = n // _U1E6
    _put_six(out, pos + 1, upper)
    _put_six(out, pos + 7, n - upper * _U1E6)
    if -4 <= e10 < 0:  # 0.000ddd: the digits move right instead
        shift = -e10
        for i in range(SIGNIFICANT, 0, -1):
            out[pos + i + shift] = out[pos + i]
        out[pos], out[pos + 1] = 48, 46  # "0."
        for i in range(pos + 2, pos + 1 + shift):
            out[i] = 48
        end = pos + 1 + shift + SIGNIFICANT
        while out[end - 1] == 48:
            end -= 1
        return end
    end = pos + 1 + SIGNIFICANT
    while out[end - 1] == 48:  # trailing zeros go (the first digit is never 0)
        end -= 1
    if 0 <= e10 < SIGNIFICANT:  # fixed: e10 + 1 digits before the point
        whole = e10 + 1
        for i in range(pos, pos + whole):
            out[i] = out[i + 1]
        if end <= pos + 1 + whole:  # an integer: its digits, zeros included
            return pos + whole
        out[pos + whole] = 46  # "."
        return end
    out[pos] = out[pos + 1]
    if end > pos + 2:
        out[pos + 1] = 46  # "."
    else:
        end = pos + 1
    out[end] = 101  # "e"
    out[end + 1] = 45 if e10 < 0 else 43
    end += 2
    exponent = -e10 if e10 < 0 else e10
    if exponent >= 100:
        out[end] = 48 + exponent // 100
        end += 1
    out[end], out[end + 1] = 48 + exponent // 10 % 10, 48 + exponent % 10
    return end + 2


@inlined_njit
def put_number(x, out, pos):
    """``'%.12g' % x`` into ``out`` at ``pos``; the position after it, or -1 when the rounding is
    too close to call (or ``x`` is outside the table's range) and Python must format it."""
    n, e10 = _decide(x, np.array([x]).view(np.uint64)[0])
    return _put_decided(x, n, e10, out, pos)


@typed_njit
def format_rows(table, start, end, out):
    """Rows ``start`` to ``end`` (the columns of ``table``, one CSV row each) into ``out``, which
    holds at least ``(end - start) * table.shape[0] * FIELD_BYTES`` bytes. Returns (bytes written,
    the row it stopped at): ``end``, or the first row with a number only Python can format.

    Two passes: the digits of every number first, column by column, which depend on nothing but
    the number (so the CPU overlaps one number's long chain of dependent operations with the next
    ones', and a column's numbers take the same branches), then the text, row by row, where each
    number's place depends on the one before it. ``table`` is C-contiguous."""
    width = table.shape[0]
    bits = table.view(np.uint64)
    digits = np.empty((end - start) * width, dtype=np.uint64)
    exponents = np.empty((end - start) * width, dtype=np.int64)
    for j in range(width):  # column by column: the memory in order, and alike numbers in a row
        for k in range(start, end):
            i = (k - start) * width + j
            digits[i], exponents[i] = _decide(table[j, k], bits[j, k])
    pos = 0
    i = 0
    for k in range(start, end):
        row_start = pos
        for j in range(width):
            pos = _put_decided(table[j, k], digits[i], exponents[i], out, pos)
            if pos < 0:
                return row_start, k
            out[pos] = 44 if j < width - 1 else 10
            pos += 1
            i += 1
    return pos, end


_EXACT_TENS = np.array([10.0 ** k for k in range(23)])  # 10^0 .. 10^22: exact doubles


@typed_njit
def _as_logged(table, out, undecided):
    """``out[j, k] = float('%.12g' % table[j, k])`` where that is decided here, else
    ``undecided[j, k] = True``. Twelve digits n and a decimal exponent give the value n·10^p with
    n < 2^53 exact; for |p| <= 22, 10^|p| is exact too, so one IEEE product or quotient is the
    correctly rounded double that parsing the text gives (the fast path of Clinger's algorithm)."""
    bits = table.view(np.uint64)
    for j in range(table.shape[0]):
        for k in range(table.shape[1]):
            x = table[j, k]
            if x == 0.0 or not math.isfinite(x):
                out[j, k] = x  # "0", "-0", "inf", "-inf", "nan" read back as themselves (a NaN as NaN)
                continue
            n, e10 = _decide(x, bits[j, k])
            p = e10 - (SIGNIFICANT - 1)
            if e10 == UNDECIDED or p > 22 or p < -22:
                undecided[j, k] = True
                continue
            value = float(n) * _EXACT_TENS[p] if p >= 0 else float(n) / _EXACT_TENS[-p]
            out[j, k] = -value if x < 0.0 else value


def as_logged(table: Any) -> np.ndarray:
    """Each number of ``table`` as ``log.csv`` holds it: ``float('%.12g' % x)``, bit for bit, so
    that ``log.mat`` can be written from a compiled run's table without reading its CSV back."""
    table = np.ascontiguousarray(table, dtype=np.float64)
    out = np.empty_like(table)
    undecided = np.zeros(table.shape, dtype=np.bool_)
    _as_logged(table, out, undecided)
    for j, k in zip(*np.nonzero(undecided)):
        out[j, k] = float("%.12g" % table[j, k])
    return out


class RowWriter:
    """Writes blocks of a (columns, ticks) table as CSV rows to a binary file, compiled, with the
    rare undecidable row formatted by Python; :attr:`python_rows` counts those."""

    def __init__(self, width: int, block_rows: int = 1000):
        self.width = width
        self.block_rows = block_rows
        self._buffer = np.empty(block_rows * width * FIELD_BYTES, dtype=np.uint8)
        self._python_row = ",".join(["%.12g"] * width) + "\n"
        self.python_rows = 0

    def write(self, file: IO[bytes], table: Any, start: int, end: int) -> None:
        """Rows ``start`` to ``end`` of ``table`` (shape (width, ticks)) to ``file``."""
        buffer = self._buffer
        if not table.flags.c_contiguous:  # format_rows reads the numbers' bits through a view
            table = np.ascontiguousarray(table)
        while start < end:
            stop = min(end, start + self.block_rows)
            size, reached = format_rows(table, start, stop, buffer)
            file.write(buffer.data[:size])
            if reached < stop:
                file.write((self._python_row % tuple(table[:, reached].tolist())).encode("ascii"))
                self.python_rows += 1
                reached += 1
            start = reached

    def text(self, table: Any, start: int = 0, end: int | None = None) -> bytes:
        """The rows as bytes (for tests and small tables)."""
        import io

        sink = io.BytesIO()
        self.write(sink, table, start, table.shape[1] if end is None else end)
        return sink.getvalue()


def warm_up() -> None:
    """Compile (or load from the cache) :func:`format_rows` for a float64 table and a uint8 buffer."""
    format_rows(np.zeros((1, 1)), 0, 1, np.empty(FIELD_BYTES, dtype=np.uint8))

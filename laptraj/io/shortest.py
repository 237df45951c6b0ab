"""Shortest round-trip text of many floats at once, in numpy: ``repr``'s bytes.

:func:`json_numbers` writes a float table as ``json.dumps(table.tolist(),
separators=(",", ":"))`` does, byte for byte, in a fixed number of numpy
calls (about 80 for any table up to a chunk) instead of one ``repr`` per
number: a replanning session's plan line (2000 numbers) in about 0.29 ms
where ``str`` of the row lists takes 1.4 ms and pyarrow's cast and CSV
writer 0.34 ms (CPU, one process, 2026-12-22), with no optional dependency.

The method, for each ``x`` with ``2**-13 <= |x| < 2**49`` (repr's
positional layout; other numbers, zeros and a few undecided cases below
are formatted by ``repr``):

1. ``y = |x| * 10**s`` with ``s`` from the binary exponent so that ``y`` lies
   in ``[1e16, 2e17)``, exactly, as the integer ``H`` plus ``lo`` (|lo| <=
   1/2): Dekker's product of ``|x|`` and the exact power of ten. A decimal
   with its last digit at ``10**j`` (in units of ``10**-s``) reads back as
   ``x`` when it lies within half an ulp of ``x`` (``h``, also scaled by
   ``10**s``, exact) of ``y``.
2. 15 significant digits or fewer: the nearest 15-digit decimal ``d15``
   reads back as ``x`` exactly when ``d15 / 10**(s - 2) == |x|`` (an
   integer below 2**53 over an exact power of ten: one correctly rounded
   division). Then ``d15`` is the only such decimal (the interval is
   narrower than 100 units), and the shortest is ``d15`` without its
   trailing zeros.
3. Otherwise 16 or 17 digits: the multiple of 10 nearest to ``y`` within
   ``h`` gives 16 (the nearer of the two around ``y``), else ``H`` itself
   (17 digits always suffice). A distance within 1e-9 of ``h``, two
   candidates equally near, or a power of two (whose interval is lopsided)
   is left to ``repr``.
4. The digits (in groups of four, by table) with a 0 at the point's place,
   the point and the sign written in, and the bytes of every number picked
   out by a row mask (by table).

Repr's shortest digits are the shortest decimal that reads back, the
nearest of those to ``x``: what steps 2-3 find. The tests compare every
path with ``repr`` on random bit patterns, short decimals, whole numbers,
powers of two and ten and their neighbours.
"""

from __future__ import annotations

import threading

import numpy as np

_SPLIT = 134217729.0  # 2**27 + 1: Veltkamp's split of a double into two halves
#: Powers of ten as integers (10**18 from index 18 on: only divided by, where the
#: dividend is smaller) and nine times them.
_I10 = np.array([10 ** min(k, 18) for k in range(23)], dtype=np.int64)
_I10X9 = 9 * _I10
#: The four-digit groups 0000..9999, then the separators "," and "],[".
_TAB4 = np.frombuffer(b"".join(b"%04d" % i for i in range(10000)) + b",   ],[ ",
                      dtype=np.uint32)
_COMMA, _CLOSE = 10000, 10001
#: Trailing zeros of a four-digit group (4 for 0000, where more may follow).
_TZ4 = np.array([4] + [len(str(i)) - len(str(i).rstrip("0")) for i in range(1, 10000)])
#: Biased exponents 1010..1071: 2**-13 <= |x| < 2**49, positional in repr.
_FAST_LOW, _FAST_SPAN = 1010, 61
#: Bytes per number in the work rows: 24 digits, then the separator.
WIDTH = 28
#: Numbers formatted per pass (bounds the work buffers: about 250 bytes a number).
CHUNK = 1 << 15


def _exponent_tables() -> tuple[np.ndarray, ...]:
    """By biased binary exponent: ``s``, ``10**(s - 2)``, ``10**s``, its Veltkamp
    halves, and half an ulp of ``x`` times ``10**s``."""
    eb = np.arange(2048)
    k = np.floor((eb - 1023) * np.log10(2.0)).astype(np.int64)  # 10**k <= 2**(eb-1023)
    s = np.clip(16 - k, 2, 22)
    power = np.array([10.0 ** int(i) for i in s])
    c = _SPLIT * power
    high = c - (c - power)
    half_ulp = power * np.ldexp(1.0, np.clip(eb - 1076, -1074, 1023).astype(np.int32))
    return (s.astype(np.intp), np.array([10.0 ** int(i - 2) for i in s]), power, high,
            power - high, half_ulp)


_S, _P2, _P, _PH, _PL, _HALF = _exponent_tables()


def _masks() -> np.ndarray:
    """Row masks by key ``2 * first + closes``: bytes ``first..23`` (the number) and
    the separator (1 byte, or 3 for "],[")."""
    m = np.zeros((2 * 25, WIDTH), dtype=bool)
    for first in range(25):
        m[2 * first, first:25] = True
        m[2 * first + 1, first:27] = True
    return m.view(np.dtype((np.void, WIDTH))).ravel()


_MASKS = _masks()


class _Work:
    """The buffers of one chunk shape, kept between calls (a session formats one
    shape again and again)."""

    def __init__(self, count: int, width: int):
        self.closes = np.zeros(count, dtype=np.intp)  # 1 where "],[" follows
        self.groups = np.zeros((count, 7), dtype=np.int64)  # 6 digit groups, separator
        self.groups[:, 6] = _COMMA
        if width:
            self.closes[width - 1::width] = 1
            self.groups[width - 1::width, 6] = _CLOSE
        self.last = np.arange(23, count * WIDTH, WIDTH)  # each row's last digit
        self.block = np.empty((count, 7), dtype=np.uint32)
        self.mask = np.empty(count, dtype=_MASKS.dtype)


_LOCAL = threading.local()  # each thread its own buffers


def _work(count: int, width: int) -> _Work:
    works = getattr(_LOCAL, "works", None)
    if works is None:
        works = _LOCAL.works = {}
    work = works.get((count, width))
    if work is None:
        if len(works) >= 8:
            works.clear()
        work = works[(count, width)] = _Work(count, width)
    return work


def json_numbers(table: np.ndarray, rows: bool = True) -> bytes:
    """``json.dumps(table.tolist(), separators=(",", ":"))`` of a finite float table
    (n, k), as ASCII bytes; with ``rows=False`` the flat list of its numbers.

    The caller checks that every number is finite and the table not empty.
    """
    return b"".join(json_pieces(table, rows))


def json_pieces(table: np.ndarray, rows: bool = True) -> list:
    """:func:`json_numbers` as pieces (bytes and uint8 arrays) to be joined: a
    caller that joins them with more text copies the numbers once."""
    table = np.asarray(table, dtype=float)
    values = np.ascontiguousarray(table).ravel()
    width = table.shape[1] if rows else 0
    step = max(CHUNK // max(width, 1), 1) * max(width, 1)
    sep, cut = (b"],[", 3) if rows else (b",", 1)
    pieces: list = [b"[[" if rows else b"["]
    for i in range(0, len(values), step):
        if i:
            pieces.append(sep)
        pieces.append(_numbers(values[i:i + step], width)[:-cut])
    pieces.append(b"]]" if rows else b"]")
    return pieces


def _numbers(v: np.ndarray, width: int) -> np.ndarray:
    """The bytes (uint8) of the numbers of ``v``, each followed by ``,`` (or ``],[``
    after every ``width``-th)."""
    n = len(v)
    work = _work(n, width)
    bits = v.view(np.int64)
    eb = bits >> 52
    eb &= 0x7FF
    off = (eb - _FAST_LOW).view(np.uint64) > _FAST_SPAN
    eb[off] = 1023
    a = np.abs(v)
    a[off] = 1.5
    # 15 significant digits or fewer (step 2)
    p2 = _P2[eb]
    d15 = a * p2
    np.rint(d15, out=d15)
    short = d15 / p2 == a
    # y = a * 10**s = H + lo exactly (step 1)
    power, high, low = _P[eb], _PH[eb], _PL[eb]
    y = a * power
    c = _SPLIT * a
    ah = c - (c - a)
    a -= ah  # its low half
    lo = ah * high
    lo -= y
    lo += a * high
    lo += ah * low
    lo += a * low
    whole = np.rint(lo)
    lo -= whole
    H = y.astype(np.int64)
    H += whole.astype(np.int64)
    # 16 digits or 17 (step 3)
    q, r = np.divmod(H, 10)
    below = r + lo
    np.abs(below, out=below)
    above = 10 - r
    above = above - lo
    np.abs(above, out=above)
    near = np.minimum(below, above)
    h = _HALF[eb]
    sixteen = near < h
    q += above < below
    near -= h
    np.abs(near, out=near)
    above -= below
    np.abs(above, out=above)
    np.minimum(near, above, out=near)
    undecided = near <= 1e-9
    undecided |= np.abs(lo) == 0.5
    undecided |= (bits << 12) == 0
    undecided |= off
    D = np.where(sixteen, q, H)
    j = sixteen.astype(np.intp)  # the last digit's place: 10**j units
    # 15 digits or fewer: d15 without its trailing zeros (by table, four at a time)
    d15 = d15.astype(np.int64)
    last4 = d15 % 10000
    z = _TZ4[last4]
    d15 //= _I10[z]
    z += 2
    np.copyto(j, z, where=short)
    np.copyto(D, d15, where=short)
    more = np.flatnonzero(short & (last4 == 0))
    if more.size:  # four trailing zeros or more
        for i, value in zip(more.tolist(), d15[more].tolist(), strict=True):
            digits, zeros = int(value), 0
            while digits % 10 == 0:
                digits //= 10
                zeros += 1
            D[i] = digits
            j[i] += zeros
    f = _S[eb]
    f -= j  # digits after the point
    point = _I10[17 - j] <= D
    point = point - f
    point += 17
    point -= j  # the decimal exponent: digits before the point
    undecided |= (point + 3).view(np.uint64) > 19  # positional from 1e-4 to 1e16
    if (f <= 0).any():  # whole numbers: one 0 after the point
        D = D * _I10[np.maximum(1 - f, 0)]
        np.maximum(f, 1, out=f)
    np.maximum(point, 1, out=point)
    # step 4: the digits with a 0 at the point's place (the integer part moved up)
    D += (D // _I10[f]) * _I10X9[f]
    g = work.groups
    q1, low8 = np.divmod(D, 100_000_000)
    np.divmod(q1, 100_000_000, out=(g[:, 1], q1))
    np.divmod(q1, 10_000, out=(g[:, 2], g[:, 3]))
    np.divmod(low8, 10_000, out=(g[:, 4], g[:, 5]))
    block = np.take(_TAB4, g, out=work.block, mode="clip")
    flat = block.view(np.uint8).ravel()
    at = work.last - f
    flat[at] = 46  # '.'
    at -= point
    at -= 1
    flat[at] = 45  # '-' (kept for the negative numbers only)
    at -= work.last  # the mask key: 2 * the first byte kept + closes
    at += 23 + (bits >= 0)
    at *= 2
    at += work.closes
    fall = np.flatnonzero(undecided)
    if fall.size:
        texts = [repr(x).encode() for x in v[fall].tolist()]
        kinds = dict.fromkeys(texts)
        index = {t: i for i, t in enumerate(kinds)}
        cells = np.zeros((len(index), 24), dtype=np.uint8)
        first = np.empty(len(index), dtype=np.intp)
        for t, i in index.items():
            cells[i, 24 - len(t):] = np.frombuffer(t, dtype=np.uint8)
            first[i] = 24 - len(t)
        which = np.array([index[t] for t in texts], dtype=np.intp)
        flat.reshape(n, WIDTH)[fall, :24] = cells[which]
        at[fall] = 2 * first[which] + work.closes[fall]
    mask = np.take(_MASKS, at, out=work.mask, mode="clip").view(bool)
    return flat[mask]

"""Normal equations of relaxed ARAP on a closed path (``closed: true``): a cyclic band.

On a loop every sample ``i`` has a term of eq 21, touching ``p_{i-1}, p_i,
p_{i+1}`` (indices mod n), so the (Gauss-)Newton matrix is block
pentadiagonal plus corner blocks coupling samples ``n-2, n-1`` with ``0, 1``.
Ordering the unknowns ``0, n-1, 1, n-2, 2, ...`` (each sample next to the one
opposite it) puts every cyclic neighbour within 2 places, hence every term's
three samples within 4: the matrix is an ordinary symmetric band of (scalar)
upper bandwidth ``5k - 1`` in that order, and each damped step is still one
banded Cholesky factorization, O(n k^3) (about 3x the open path's work, with
no low-rank correction to lose accuracy in). The terms are those of the open
polyline ``p_{n-1}, p_0, ..., p_{n-1}, p_0``
(:func:`laptraj.solvers.arap.geometry._wrapped`); the first and last of its
samples are the same unknowns as ``p_{n-1}`` and ``p_0``.
"""

from __future__ import annotations

import numpy as np

from laptraj.solvers.arap.geometry import _wrapped_columns
from laptraj.solvers.arap.normal import _band_buffers, _NormalEquations
from laptraj.solvers.banded import interleaved_order


class _CyclicNormalEquations(_NormalEquations):
    """:class:`~laptraj.solvers.arap.normal._NormalEquations` of a loop of n >= 3 samples.

    The band, the gradient and the diagonal are in the interleaved order
    (:func:`laptraj.solvers.banded.interleaved_order`); :meth:`move` returns a step to the samples'
    order, :meth:`columns` gives the wrapped samples the n terms see.
    """

    open_path = False  # interleaved: the blocks are added one by one (_fill)

    def __init__(self, n: int, k: int, free: np.ndarray):
        self.n, self.k = n, k
        self.u = 5 * k - 1
        self.size = n * k
        self.order = interleaved_order(n)
        self.position = np.argsort(self.order)  # sample -> its place in the order
        wrapped = np.concatenate(([n - 1], np.arange(n), [0]))
        self.places = self.position[wrapped] * k  # first unknown of each wrapped sample
        self._run_cache: dict = {}
        self.band, self.lower, self.work = _band_buffers(self.u, self.size)
        self.set_free(free)

    def set_free(self, free: np.ndarray) -> None:
        """Which samples are free, a mask (n,) in the samples' own order."""
        super().set_free(np.asarray(free, dtype=bool)[self.order])

    def columns(self, points: np.ndarray) -> np.ndarray:
        return _wrapped_columns(points)

    def move(self, step: np.ndarray) -> np.ndarray:
        return step.reshape(self.n, self.k)[self.position].T

    def _fill(self, blocks: list, local, curvature: list):
        n, k, u = self.n, self.k, self.u
        band = self.band
        band.fill(0.0)
        self._add(band, blocks)
        diag = band[u].copy()  # the Gauss-Newton part only
        self._add(band, curvature)
        wrapped = np.zeros((n + 2, k))
        for j in range(3):
            wrapped[j : j + n] += local[j].T
        per_sample = wrapped[1 : n + 1]
        per_sample[n - 1] += wrapped[0]
        per_sample[0] += wrapped[n + 1]
        grad = per_sample[self.order].ravel()
        self._hold_fixed(band, grad, diag)
        return band, grad, diag

    def _add(self, band: np.ndarray, blocks: list) -> None:
        """``band += sign * block`` for each ``(i, j, block (k, k, n), sign)``.

        ``block[:, :, t]`` couples the wrapped samples ``t + i`` and ``t + j``;
        an entry below the diagonal (in the interleaved order) is added as
        its mirror above it. Over a run of terms (:meth:`_runs`) both places
        move by the same stride, so each entry of a block is one strided
        slice of a band row, as on an open path.
        """
        k, u = self.k, self.u
        for i, j, block, sign in blocks:
            for a, b, first, second, stride in self._runs(i, j):
                for c1 in range(k):
                    for c2 in range(k):
                        if i == j and c2 < c1:  # the lower triangle of a diagonal block
                            continue
                        row, col = first + c1, second + c2
                        top, right = (row, col) if row <= col else (col, row)
                        stop = right + stride * (b - a)
                        cells = band[u - (right - top),
                                     right : (stop if stop >= 0 else None) : stride]
                        if sign > 0:
                            cells += block[c1, c2, a:b]
                        else:
                            cells -= block[c1, c2, a:b]

    def _runs(self, i: int, j: int) -> list:
        """Runs ``(a, b, first, second, stride)`` of the terms ``a <= t < b``.

        Term ``t``'s wrapped samples ``t + i`` and ``t + j`` have their first
        unknowns at ``first + stride (t - a)`` and ``second + stride (t - a)``.
        A handful of runs (the order turns at sample 0 and halfway).
        """
        key = (i, j)
        if key not in self._run_cache:
            n = self.n
            first, second = self.places[i : i + n], self.places[j : j + n]
            step_first, step_second = np.diff(first), np.diff(second)
            split = step_first != step_second
            split[1:] |= step_first[1:] != step_first[:-1]
            starts = np.concatenate(([0], np.flatnonzero(split) + 1, [n]))
            runs = []
            for a, b in zip(starts[:-1], starts[1:], strict=True):
                if b > a:
                    stride = int(step_first[a]) if b - a > 1 else 1
                    runs.append((int(a), int(b), int(first[a]), int(second[a]), stride))
            self._run_cache[key] = runs
        return self._run_cache[key]


def normal_equations(n: int, k: int, free: np.ndarray, closed: bool) -> _NormalEquations:
    """The normal equations of an open path, or of a loop when ``closed``."""
    return _CyclicNormalEquations(n, k, free) if closed else _NormalEquations(n, k, free)

"""Banded normal equations and Levenberg-Marquardt damping for relaxed ARAP.

Every term of eq 21 touches three consecutive samples, so the
(Gauss-)Newton matrix is block pentadiagonal: :class:`_NormalEquations`
assembles it in LAPACK band storage, and :func:`_damped_step` solves
``(A + lambda D) step = -J^T r`` by one banded Cholesky factorization,
O(n d^3). :class:`_Damping` holds ``lambda`` and the scaling ``D``
(Nielsen's update, Moré's scaling). Shared by the exact solver
(:mod:`laptraj.solvers.arap.lm`) and the paper's approximation
(:mod:`laptraj.solvers.arap.fast`), with the stall rule both use.
"""

from __future__ import annotations

import numpy as np

from laptraj.solvers.lapack import lapack as _lapack

#: relaxed: a run of this many accepted steps each lowering the cost by at
#: most STALL_DECREASE (relative) and by more than STALL_RATIO times the step
#: before (a crawl, not a fast linear convergence) counts as converged.
STALL_DECREASE = 1e-6

STALL_ITERATIONS = 5

STALL_RATIO = 0.5

_DAMPING0 = 1e-9  # initial damping, relative to the Gauss-Newton diagonal (2-D)

#: A warm descent (near a minimum another descent has found: the fine level
#: of coarse-to-fine solving, a replanning step) starts with the damping that
#: descent ended with, but not below this (relative to the Gauss-Newton
#: diagonal): a few ulps, below which ``lambda D`` is lost to rounding in
#: ``A + lambda D`` and from which a run of accepted steps would drive it to
#: 0, where a rejected step could no longer raise it.
WARM_DAMPING_FLOOR = 1e-15

_SHRINK = 0.1  # strongest damping decrease after a very good step (Nielsen)

_MAX_DAMPING = 1e20


class _NormalEquations:
    """Assembles the (Gauss-)Newton matrix and ``J^T r`` in LAPACK upper band storage.

    Unknowns are ordered sample by sample (``p_0x, p_0y, p_1x, ...``). A term
    touches 3 samples, so the matrix is block pentadiagonal with (k, k)
    blocks (k unknowns per sample), scalar upper bandwidth ``3k - 1``. Each
    (k, k) block entry of sample offset 0, 1 or 2 is one strided row of the
    band, into which every term's contribution is added as a shifted slice
    (:meth:`_fill`); fixed samples get identity rows and columns, which is
    the same as removing them. The band and the copy a damped solve
    factorizes are allocated once and reused (at n = 1e6 they are 100 MB
    each). The band is the head of a buffer ``u`` columns longer, so that
    the same matrix in LAPACK's lower band storage is a strided view of it
    (:attr:`lower`, :func:`_band_buffers`): a damped solve factorizes that,
    about 1.7x faster (:func:`_damped_step`).

    Extra terms of the objective (constraints) enter as more curvature
    blocks ``{(j, l): (k, k, m)}`` between a term's samples ``t + j`` and
    ``t + l`` and as more gradient, through the same :meth:`_fill`.
    """

    #: The samples in their own order, a band of bandwidth 3k - 1 (not so on a
    #: loop, :mod:`laptraj.solvers.arap.cyclic`): what :meth:`assemble_edges`'
    #: direct form writes.
    open_path = True

    def __init__(self, n: int, k: int, free: np.ndarray):
        self.n, self.k = n, k
        self.u = 3 * k - 1
        self.size = n * k
        self.band, self.lower, self.work = _band_buffers(self.u, self.size)
        self.set_free(free)

    def set_free(self, free: np.ndarray) -> None:
        fixed = np.flatnonzero(~free)
        self.fixed = fixed
        unknowns = (fixed[:, None] * self.k + np.arange(self.k)).ravel()
        self.fixed_unknowns = unknowns
        # Band entries (row u - dist, column j) of the fixed unknowns' rows:
        # A[f, f + dist] sits at column f + dist.
        rows, cols = [], []
        for dist in range(1, self.u + 1):
            inside = unknowns[unknowns + dist < self.size]
            rows.append(np.full(len(inside), self.u - dist))
            cols.append(inside + dist)
        self.fixed_rows = np.concatenate(rows) if rows else np.zeros(0, dtype=int)
        self.fixed_cols = np.concatenate(cols) if cols else np.zeros(0, dtype=int)

    def assemble(self, g: np.ndarray, r: np.ndarray, curvature: dict | None = None):
        """Band (3k, n k), gradient ``J^T r`` (n k,) and Gauss-Newton diagonal (n k,).

        Parameters
        ----------
        g : ndarray, shape (R, 3, k, m)
            Gradient of residual row ``R`` of term ``t`` with respect to its
            samples ``t, t + 1, t + 2``; rows beyond ``len(r)`` only add
            curvature (pseudo-residuals with value 0).
        r : ndarray, shape (2, m)
            The residuals.
        curvature : dict, optional
            Second-order blocks ``{(j, l): (k, k, m)}`` (``j <= l``) of each
            term's samples ``t + j`` and ``t + l``.

        Returns
        -------
        band : ndarray, shape (3k, n k)
            The matrix in LAPACK upper band storage; the system's own
            buffer, overwritten by the next call.
        grad, diag : ndarray, shape (n k,)
        """
        blocks = [(i, j, _outer_sum(g[:, i], g[:, j]), 1.0) for i in range(3)
                  for j in range(i, 3)]
        local = g[0] * r[0] + g[1] * r[1]  # (3, k, m)
        return self._fill(blocks, local, _signed(curvature))

    def assemble_edges(self, x: np.ndarray, y: np.ndarray, r: np.ndarray,
                       curvature: dict | None = None, edge_curvature: tuple | None = None):
        """:meth:`assemble` from the gradients on the edges ``a = p_1 - p_0``, ``b = p_2 - p_1``.

        The sample gradients are ``(-x, x - y, y)``: the matrix is ``D^T H D``
        with ``D`` the edge differences ``c_e = p_{e+1} - p_e`` and ``H`` the
        block-tridiagonal matrix of the edges (term ``t``: ``X X^T`` on edge
        ``t``, ``Y Y^T`` on edge ``t + 1``, ``X Y^T`` between them). Its
        sample blocks are then
        ``A_{s,s} = H_{s-1,s-1} + H_{s,s} - H_{s-1,s} - H_{s,s-1}``,
        ``A_{s,s+1} = H_{s-1,s} - H_{s,s} + H_{s,s+1}`` and
        ``A_{s,s+2} = -H_{s,s+1}``: three outer sums and a few shifted sums,
        written into the band once (no (R, 3, k, m) array, no per-block
        passes over the band). A loop's interleaved band
        (:attr:`open_path` False) takes the blocks one by one instead.

        Parameters
        ----------
        x, y : ndarray, shape (R, k, m)
            As :class:`~laptraj.solvers.arap.linearization._Linearization`.
        r, curvature
            As :meth:`assemble`.
        edge_curvature : (haa, hbb) or (haa, hbb, hab), optional
            Curvature blocks (k, k, m) on ``a`` and on ``b`` (2-D Newton
            terms): added to the edges' diagonal blocks of ``H``; ``hab``
            (rows ``a``, columns ``b``: the cone curvature of
            :func:`.lm._cone_edge_blocks`) to the blocks between them.
        """
        if not self.open_path:
            return self._assemble_edge_blocks(x, y, r, curvature, edge_curvature)
        n, k, u = self.n, self.k, self.u
        m = n - 2
        # Edge e sits at index e + 1 of the padded arrays; indices 0 and n are zero.
        hd = np.zeros((k, k, n + 1))  # H_{e,e}
        ho = np.zeros((k, k, n))  # H_{e,e+1} at index e + 1, e = -1 .. n - 2
        np.einsum("rim,rjm->ijm", x, y, out=ho[:, :, 1:m + 1])
        hd[:, :, 1:m + 1] = _outer_sum(x, x)
        hd[:, :, 2:m + 2] += _outer_sum(y, y)
        # The Gauss-Newton diagonal: A_{s,s} entries (c, c).
        hdd, hod = hd.diagonal(0, 0, 1), ho.diagonal(0, 0, 1)  # (n + 1, k), (n, k)
        diag = hdd[:-1] + hdd[1:]
        diag -= 2.0 * hod
        if edge_curvature is not None:
            haa, hbb = edge_curvature[:2]
            hd[:, :, 1:m + 1] += haa
            hd[:, :, 2:m + 2] += hbb
            if len(edge_curvature) > 2:
                ho[:, :, 1:m + 1] += edge_curvature[2]
        a0 = hd[:, :, :-1] + hd[:, :, 1:]
        a0 -= ho
        a0 -= ho.transpose(1, 0, 2)
        a1 = ho[:, :, :-1] - hd[:, :, 1:-1]
        a1 += ho[:, :, 1:]
        band = self.band
        band.fill(0.0)
        # Unknown (s, c2) of band row u - dist: band[u - dist, s k + c2].
        view = band.T.reshape(n, k, u + 1)
        for c1 in range(k):
            for c2 in range(k):
                if c2 >= c1:
                    view[:, c2, u - (c2 - c1)] = a0[c1, c2]
                view[1:, c2, u - (k + c2 - c1)] = a1[c1, c2]
                np.negative(ho[c1, c2, 1:m + 1], out=view[2:, c2, u - (2 * k + c2 - c1)])
        if curvature:
            self._add(band, _signed(curvature))
        edge_grad = np.zeros((k, n + 1))
        edge_grad[:, 1:m + 1] = x[0] * r[0] + x[1] * r[1]
        edge_grad[:, 2:m + 2] += y[0] * r[0] + y[1] * r[1]
        grad = np.ascontiguousarray((edge_grad[:, :-1] - edge_grad[:, 1:]).T).ravel()
        diag = diag.ravel()
        self._hold_fixed(band, grad, diag)
        return band, grad, diag

    def _assemble_edge_blocks(self, x: np.ndarray, y: np.ndarray, r: np.ndarray,
                              curvature: dict | None = None,
                              edge_curvature: tuple | None = None):
        """:meth:`assemble_edges` block by block, through :meth:`_fill` (any band layout).

        The sample gradients are ``(-x, x - y, y)``, so the six sample blocks
        are signed sums of three outer sums (``X X^T``, ``X Y^T``, ``Y Y^T``),
        added into the band one by one: half the work of :meth:`assemble`
        and no (R, 3, k, m) array or summed blocks (at n = 1e6 each block is
        32 MB). The curvature ``(haa, hbb)`` on the edges is added the same
        way (``a = p_1 - p_0``: ``+haa`` on samples (0, 0) and (1, 1), ``-haa``
        on (0, 1); likewise ``hbb``). Parameters as :meth:`assemble_edges`.
        """
        xx, xy, yy = _outer_sum(x, x), _outer_sum(x, y), _outer_sum(y, y)
        yx = np.swapaxes(xy, 0, 1)
        blocks = [(0, 0, xx, 1.0), (1, 1, xx, 1.0), (1, 1, xy, -1.0), (1, 1, yx, -1.0),
                  (1, 1, yy, 1.0), (2, 2, yy, 1.0), (0, 1, xy, 1.0), (0, 1, xx, -1.0),
                  (1, 2, xy, 1.0), (1, 2, yy, -1.0), (0, 2, xy, -1.0)]
        ex = x[0] * r[0] + x[1] * r[1]
        ey = y[0] * r[0] + y[1] * r[1]
        extra = _signed(curvature)
        if edge_curvature is not None:
            haa, hbb = edge_curvature[:2]
            extra += [(0, 0, haa, 1.0), (0, 1, haa, -1.0), (1, 1, haa, 1.0),
                      (1, 1, hbb, 1.0), (1, 2, hbb, -1.0), (2, 2, hbb, 1.0)]
            if len(edge_curvature) > 2:
                hab = edge_curvature[2]
                extra += [(0, 1, hab, 1.0), (1, 1, hab, -1.0),
                          (1, 1, np.swapaxes(hab, 0, 1), -1.0), (1, 2, hab, 1.0),
                          (0, 2, hab, -1.0)]
        return self._fill(blocks, (-ex, ex - ey, ey), extra)

    def _fill(self, blocks: list, local, curvature: list):
        """Add the per-term blocks and gradients (one per sample of a term) into the band."""
        n, k, u = self.n, self.k, self.u
        m = n - 2
        band = self.band
        band.fill(0.0)
        self._add(band, blocks)
        diag = band[u].copy()  # the Gauss-Newton part only
        self._add(band, curvature)
        per_sample = np.zeros((n, k))
        for j in range(3):
            per_sample[j : j + m] += local[j].T
        grad = per_sample.ravel()
        self._hold_fixed(band, grad, diag)
        return band, grad, diag

    def _hold_fixed(self, band: np.ndarray, grad: np.ndarray, diag: np.ndarray) -> None:
        """Fixed samples: identity rows and columns, no gradient."""
        band[:, self.fixed_unknowns] = 0.0
        band[self.fixed_rows, self.fixed_cols] = 0.0
        band[self.u, self.fixed_unknowns] = 1.0
        grad[self.fixed_unknowns] = 0.0
        diag[self.fixed_unknowns] = 0.0

    def columns(self, points: np.ndarray) -> np.ndarray:
        """The component-major samples (d, n) as the terms see them (open path: themselves)."""
        return points

    def move(self, step: np.ndarray) -> np.ndarray:
        """A solved step (n k,) as a component-major move (k, n) of the samples."""
        return step.reshape(self.n, self.k).T

    def _add(self, band: np.ndarray, blocks: list) -> None:
        """``band += sign * block`` for each ``(i, j, block (k, k, m), sign)``.

        ``block[:, :, t]`` couples samples ``t + i`` and ``t + j`` (``i <= j``).
        """
        k, u, m = self.k, self.u, self.n - 2
        for i, j, block, sign in blocks:
            offset = j - i
            for c1 in range(k):
                for c2 in range(k):
                    dist = offset * k + c2 - c1
                    if dist < 0:  # the lower triangle of a diagonal block
                        continue
                    # A[(t + i) k + c1, (t + j) k + c2] for t = 0 .. m - 1
                    first = j * k + c2
                    row = band[u - dist, first : first + m * k : k]
                    if sign > 0:
                        row += block[c1, c2]
                    else:
                        row -= block[c1, c2]


def _band_buffers(u: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(band, lower, work)`` for a symmetric band of upper bandwidth ``u``, (u + 1, size) each.

    ``band`` holds the matrix in LAPACK's upper band storage (``band[u + i -
    j, j] = A[i, j]``, ``i <= j``), in Fortran order (what LAPACK factorizes
    in place), at the head of a zeroed buffer ``u`` columns longer. ``lower``
    is a read-only view of the same memory in lower band storage
    (``lower[i - j, j] = A[i, j]``, ``i >= j``): ``A[j + t, j]`` is
    ``band[u - t, j + t]``, at ``t u`` places after ``band[u, j]`` in the
    buffer, so ``lower`` is the buffer from place ``u`` with strides ``(u,
    u + 1)``. Its entries past the matrix (``j + t >= size``) read the zero
    padding; LAPACK does not use them. ``work`` receives a factorization.
    """
    from numpy.lib.stride_tricks import as_strided

    buffer = np.zeros((u + 1, size + u), order="F")
    band = buffer[:, :size]
    item = buffer.itemsize
    flat = buffer.reshape(-1, order="F")
    lower = as_strided(flat[u:], shape=(u + 1, size), strides=(u * item, (u + 1) * item),
                       writeable=False)
    return band, lower, np.empty((u + 1, size), order="F")


def _signed(curvature: dict | None) -> list:
    """Curvature blocks ``{(i, j): block}`` as ``[(i, j, block, +1)]``."""
    return [] if not curvature else [(i, j, block, 1.0) for (i, j), block in curvature.items()]


def _outer_sum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum_r a[r] b[r]^T`` column by column: (R, k, m) x (R, k, m) -> (k, k, m)."""
    return np.einsum("rim,rjm->ijm", a, b)  # one output array, no (k, k, m) temporaries


class _Damping:
    """Levenberg-Marquardt damping ``lambda D``: Nielsen's update, Moré's scaling.

    ``D`` is the running maximum of the Gauss-Newton diagonal, taken per
    sample (the same for all k coordinates of a sample): invariant to
    rotations and to the segment lengths, and it damps the directions
    Gauss-Newton cannot see (torsion, d >= 3: J^T J is rank-deficient) as
    much as the others. After a rejected or poor step ``lambda`` is at least
    ``floor``.
    """

    def __init__(self, size: int, k: int, initial: float = _DAMPING0, floor: float = 0.0):
        self.value, self.growth = initial, 2.0
        self.floor = floor
        self.k = k
        self.scale = np.zeros(size // k)
        self.weights = np.zeros(size)

    def rescale(self, diag: np.ndarray) -> None:
        for c in range(self.k):  # strided maxima: faster than a reduction over (n, k)
            np.maximum(self.scale, diag[c::self.k], out=self.scale)
        floor = 1e-12 * float(self.scale.max()) + 1e-300
        weights = np.maximum(self.scale, floor)
        self.weights = np.empty(len(diag))
        for c in range(self.k):
            self.weights[c::self.k] = weights

    def accepted(self, rho: float) -> None:
        self.value *= max(_SHRINK, 1.0 - (2.0 * rho - 1.0) ** 3)
        if rho < 0.25:  # a poor step: not below the floor (see rejected)
            self.value = max(self.value, self.floor)
        self.growth = 2.0

    def rejected(self) -> None:
        # A run of good steps can leave lambda at 1e-50, where doubling it
        # would take dozens of wasted solves to have any effect.
        self.value = max(self.value * self.growth, self.floor)
        self.growth *= 2.0


def warm_damping(ended: float | None) -> float | None:
    """The initial ``lambda`` of a warm descent after one that ``ended`` with this
    damping (None: a cold start's): within [``WARM_DAMPING_FLOOR``, ``_DAMPING0``]."""
    return None if ended is None else min(max(ended, WARM_DAMPING_FLOOR), _DAMPING0)


def _damped_step(band, grad, damping: _Damping, u: int, work: np.ndarray | None = None,
                 lower: np.ndarray | None = None):
    """Solve ``(A + lambda D) step = -grad``; None if not positive definite.

    ``work`` (the band's shape) receives the factorization; a new array
    when omitted. ``lower``: the same matrix in lower band storage (the
    system's :attr:`_NormalEquations.lower`), which is factorized instead:
    LAPACK's banded Cholesky of a band this narrow works column by column,
    and its lower form's column updates (contiguous vectors) cost about
    half as much as the upper form's (strided): measured at 2 unknowns per
    sample, 0.24 ms against 0.40 ms at n = 1000 and 261 ms against 444 ms
    at n = 1e6, the change of storage included.
    """
    lapack = _lapack()
    source = band if lower is None else lower
    damped = np.array(source, order="F") if work is None else work
    if work is not None:
        np.copyto(damped, source)
    damped[0 if lower is not None else u] += damping.value * damping.weights
    _, solution, info = lapack.dpbsv(damped, -grad[:, None], lower=int(lower is not None),
                                     overwrite_ab=1, overwrite_b=1)
    if info != 0:
        return None, 0.0
    step = solution[:, 0]
    # Every entry of the step enters the second sum with a positive weight: a
    # non-finite step gives a non-finite prediction.
    predicted = float(-grad @ step + damping.value * (step * damping.weights) @ step)
    if not np.isfinite(predicted):
        return None, 0.0
    return step, predicted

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
from scipy.linalg import lapack

#: relaxed: a run of this many accepted steps each lowering the cost by at
#: most STALL_DECREASE (relative) and by more than STALL_RATIO times the step
#: before (a crawl, not a fast linear convergence) counts as converged.
STALL_DECREASE = 1e-6

STALL_ITERATIONS = 5

STALL_RATIO = 0.5

_DAMPING0 = 1e-9  # initial damping, relative to the Gauss-Newton diagonal (2-D)

_SHRINK = 0.1  # strongest damping decrease after a very good step (Nielsen)

_MAX_DAMPING = 1e20


class _NormalEquations:
    """Assembles the (Gauss-)Newton matrix and ``J^T r`` in LAPACK upper band storage.

    Unknowns are ordered sample by sample (``p_0x, p_0y, p_1x, ...``). A term
    touches 3 samples, so the matrix is block pentadiagonal with (k, k)
    blocks (k unknowns per sample), scalar upper bandwidth ``3k - 1``. The
    blocks are accumulated with shifted slice additions on (k, k, n) arrays,
    then copied into band storage; fixed samples get identity rows and
    columns, which is the same as removing them.
    """

    def __init__(self, n: int, k: int, free: np.ndarray):
        self.n, self.k = n, k
        self.u = 3 * k - 1
        self.size = n * k
        self.set_free(free)

    def set_free(self, free: np.ndarray) -> None:
        fixed = np.flatnonzero(~free)
        self.fixed = fixed
        self.fixed_up1 = fixed[fixed >= 1] - 1
        self.fixed_up2 = fixed[fixed >= 2] - 2
        self.fixed_d1 = fixed[fixed < self.n - 1]
        self.fixed_d2 = fixed[fixed < self.n - 2]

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
        """
        n, k, u = self.n, self.k, self.u
        m = n - 2
        d0 = np.zeros((k, k, n))
        d1 = np.zeros((k, k, n - 1))
        d0[:, :, :m] += _outer_sum(g[:, 0], g[:, 0])
        d0[:, :, 1 : m + 1] += _outer_sum(g[:, 1], g[:, 1])
        d0[:, :, 2:] += _outer_sum(g[:, 2], g[:, 2])
        d1[:, :, :m] += _outer_sum(g[:, 0], g[:, 1])
        d1[:, :, 1:] += _outer_sum(g[:, 1], g[:, 2])
        d2 = _outer_sum(g[:, 0], g[:, 2])
        diag = np.diagonal(d0).copy()  # (n, k), Gauss-Newton part only
        if curvature is not None:
            targets = {(0, 0): d0[:, :, :m], (1, 1): d0[:, :, 1 : m + 1], (2, 2): d0[:, :, 2:],
                       (0, 1): d1[:, :, :m], (1, 2): d1[:, :, 1:], (0, 2): d2}
            for key, block in curvature.items():
                targets[key] += block
        local = g[0] * r[0] + g[1] * r[1]  # (3, k, m)
        grad = np.zeros((k, n))
        grad[:, :m] += local[0]
        grad[:, 1 : m + 1] += local[1]
        grad[:, 2:] += local[2]
        # Fixed samples: identity rows and columns, no gradient.
        d0[:, :, self.fixed] = np.eye(k)[:, :, None]
        d1[:, :, self.fixed_d1] = 0.0
        d1[:, :, self.fixed_up1] = 0.0
        d2[:, :, self.fixed_d2] = 0.0
        d2[:, :, self.fixed_up2] = 0.0
        grad[:, self.fixed] = 0.0
        diag[self.fixed] = 0.0
        band = np.zeros((u + 1, self.size))
        for offset, block in enumerate((d0, d1, d2)):
            for c1 in range(k):
                for c2 in range(k):
                    distance = offset * k + c2 - c1
                    if distance >= 0:
                        band[u - distance, offset * k + c2 :: k] = block[c1, c2]
        return band, grad.T.ravel(), diag.ravel()


def _outer_sum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum_r a[r] b[r]^T`` column by column: (R, k, m) x (R, k, m) -> (k, k, m)."""
    out = a[0, :, None] * b[0, None]
    for row in range(1, len(a)):
        out += a[row, :, None] * b[row, None]
    return out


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
        np.maximum(self.scale, diag.reshape(-1, self.k).max(axis=1), out=self.scale)
        floor = 1e-12 * float(self.scale.max()) + 1e-300
        self.weights = np.repeat(np.maximum(self.scale, floor), self.k)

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


def _damped_step(band, grad, damping: _Damping, u: int):
    """Solve ``(A + lambda D) step = -grad``; None if not positive definite."""
    damped = band.copy()
    damped[u] += damping.value * damping.weights
    _, solution, info = lapack.dpbsv(damped, -grad[:, None], overwrite_ab=1, overwrite_b=1)
    if info != 0 or not np.all(np.isfinite(solution)):
        return None, 0.0
    step = solution[:, 0]
    predicted = float(-grad @ step + damping.value * (step * damping.weights) @ step)
    return step, predicted

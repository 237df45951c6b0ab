"""A primal-dual interior-point method for banded convex cone QPs.

The problem, in unknowns ``y`` (``N``)::

    minimise   1/2 ||M y + m0||^2 + 1/2 y^T Q y + q^T y
    subject to E y = e,   G y <= h,   (h_k0, h_k1 + y_{c_k}) in a second-order cone

(the cones are the tolerance balls ``||p_i - c|| <= r`` of one sample each).
Every row of ``M``, ``E`` and ``G`` touches a few unknowns close together in
a given order of the samples (``pos``), so every Newton system is banded.

The method is Mehrotra's predictor-corrector with Nesterov-Todd scaling of
the cones, as in CVXOPT's ``coneqp`` (Vandenberghe, "The CVXOPT linear and
quadratic cone program solvers", 2010): each iteration factorises one
Newton system and solves it twice (the affine and the combined direction).

The Newton system is never formed as normal equations: ``M^T M`` would
square the condition number of ``M`` (for the Laplacian ``cond(M) ~ n^2``).
It is solved in Bjorck's scaled augmented form, with ``w = M dy / alpha``::

    [ Q + D    alpha M^T   E^T    ] [dy ]   [r_y]
    [ M        -alpha I    0      ] [w  ] = [0  ]
    [ E        0           -delta ] [dnu]   [r_e]

(``D`` the scaled inequality and cone terms, ``alpha`` near the smallest
singular value of ``M``, ``delta`` a tiny regularisation of redundant
equality rows, removed again by iterative refinement). Its unknowns are
ordered by sample, so it is a band of width about ``4 d``, factorised by
LAPACK's banded LU with partial pivoting (``dgbtrf``): O(n d^3) time and
O(n d^2) memory per iteration, with errors of the order of
``eps * cond(M)`` instead of ``eps * cond(M)^2``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from laptraj.errors import SolverError
from laptraj.solvers.lapack import lapack as _lapack

#: Feasibility and relative duality-gap tolerances of the scaled problem.
FEAS_TOL = 1e-10
GAP_TOL = 1e-10
MAX_ITERATIONS = 80
#: Regularisation of the equality rows' block (relative), and refinement steps.
DELTA = 1e-12
REFINE = 3
#: Refine the normal equations' solves once the relative gap is below this.
REFINE_GAP = 1e-4
#: The widest band accepted (in unknowns): wider means the rows are not banded.
MAX_BAND = 64


class BandedKKTError(SolverError):
    """The Newton system could not be factorised (singular or not banded)."""


@dataclasses.dataclass
class Rows:
    """Rows over the unknowns, padded to a common width: ``A y = sum(vals * y[cols], 1)``.

    ``cols``/``vals`` ``(m, w)`` (padding: value 0), ``rhs`` ``(m,)``,
    ``anchor`` ``(m,)``: the band position of the row (its samples' middle).
    """

    cols: np.ndarray
    vals: np.ndarray
    rhs: np.ndarray
    anchor: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.rhs)

    def apply(self, y: np.ndarray) -> np.ndarray:
        """``A y``."""
        if not len(self.rhs):
            return np.zeros(0)
        return np.einsum("ij,ij->i", self.vals, y[self.cols])

    def transpose(self, v: np.ndarray, size: int) -> np.ndarray:
        """``A^T v`` of length ``size``."""
        if not len(self.rhs):
            return np.zeros(size)
        return np.bincount(self.cols.ravel(), (self.vals * v[:, None]).ravel(), minlength=size)


@dataclasses.dataclass
class ConeQP:
    """A banded cone QP (see the module docstring).

    ``Q`` is ``(rows, cols, vals)`` (symmetric, both triangles), ``pos`` the
    band position of every unknown, ``cones`` ``(k, d)`` the unknowns of
    each cone's vector part, ``hc`` ``(k, d + 1)`` its constants, ``const``
    the objective's constant (so that its value is the objective's, for the
    relative gap).
    """

    pos: np.ndarray
    M: Rows
    Q: tuple
    q: np.ndarray
    E: Rows
    G: Rows
    cones: np.ndarray
    hc: np.ndarray
    alpha: float
    const: float = 0.0
    #: Use the normal equations (:class:`NormalSystem`) with this many refinement steps.
    normal: bool = False
    refine: int = 1
    #: Parts of the Newton system that depend on ``M`` and ``Q`` only, kept
    #: between solves of the same problem (shared by rescaled copies).
    cache: dict | None = None

    @property
    def size(self) -> int:
        return len(self.pos)

    def gradient(self, y: np.ndarray) -> np.ndarray:
        """The objective's gradient ``M^T (M y + m0) + Q y + q``."""
        grad = self.M.transpose(self.M.apply(y) + self.M.rhs, self.size) + self.q
        qr, qc, qv = self.Q
        if len(qv):
            grad += np.bincount(qr, qv * y[qc], minlength=self.size)
        return grad

    def value(self, y: np.ndarray) -> float:
        """The objective at ``y``."""
        res = self.M.apply(y) + self.M.rhs
        qr, qc, qv = self.Q
        quad = float(y[qr] @ (qv * y[qc])) if len(qv) else 0.0
        return 0.5 * float(res @ res) + 0.5 * quad + float(self.q @ y) + self.const


class NewtonSystem:
    """The banded Newton system of one :class:`ConeQP`, built once, factorised per iteration.

    Unknowns ``[dy, w, dnu]`` are ordered by band position (``w`` of a row of
    ``M`` and ``dnu`` of an equality row next to the samples the row
    touches). The constant entries are placed once; each factorisation adds
    the inequality terms ``G^T diag(d) G`` and the cones' blocks.
    """

    def __init__(self, qp: ConeQP):
        N, R, me = qp.size, len(qp.M), len(qp.E)
        self.N, self.R, self.me = N, R, me
        keys = np.concatenate([qp.pos * 3 + 1, _anchor(qp.M) * 3, _anchor(qp.E) * 3 + 2])
        order = np.argsort(keys, kind="stable")
        self.place = np.empty(len(order), dtype=np.intp)
        self.place[order] = np.arange(len(order))
        self.m = len(order)
        rows, cols, vals = self._constant(qp)
        gi, gj = _pairs(qp.G.cols)
        ci, cj = _pairs(qp.cones)
        pr = self.place[np.concatenate([rows, gi.ravel(), ci.ravel()])]
        pc = self.place[np.concatenate([cols, gj.ravel(), cj.ravel()])]
        self.kl = int(max(np.max(pr - pc, initial=0), 1))
        self.ku = int(max(np.max(pc - pr, initial=0), 1))
        if max(self.kl, self.ku) > MAX_BAND:
            raise BandedKKTError(f"the Newton system is not banded (width {self.kl + self.ku})")
        self.shape = (2 * self.kl + self.ku + 1, self.m)
        flat = (self.kl + self.ku + pr - pc) * self.m + pc
        k0, k1 = len(rows), len(rows) + gi.size
        self.base = np.bincount(flat[:k0], vals, minlength=self.shape[0] * self.m)
        self.g_flat, self.c_flat = flat[k0:k1], flat[k1:]
        width = qp.G.vals.shape[1] if qp.G.vals.ndim == 2 else 0
        self.g_prod = (qp.G.vals[:, :, None] * qp.G.vals[:, None, :]).reshape(
            len(qp.G), width * width)
        self.delta = DELTA * max(float(np.abs(vals).max(initial=1.0)), 1.0)
        self.nu_diag = (self.kl + self.ku) * self.m + self.place[N + R:]
        self.lu = self.piv = self.band = None
        self.refining = True

    def _constant(self, qp: ConeQP):
        """The entries that do not change: ``Q``, ``alpha M^T``, ``M``, ``-alpha I``, ``E``."""
        N, R = self.N, self.R
        qr, qc, qv = qp.Q
        mrow = np.repeat(np.arange(R), qp.M.cols.shape[1]) + N
        erow = np.repeat(np.arange(self.me), qp.E.cols.shape[1]) + N + R
        mcol, ecol = qp.M.cols.ravel(), qp.E.cols.ravel()
        mval, evals = qp.M.vals.ravel(), qp.E.vals.ravel()
        w = np.arange(N, N + R)
        rows = np.concatenate([qr, mcol, mrow, w, ecol, erow])
        cols = np.concatenate([qc, mrow, mcol, w, erow, ecol])
        vals = np.concatenate([qv, qp.alpha * mval, mval, np.full(R, -qp.alpha), evals, evals])
        return rows.astype(np.intp), cols.astype(np.intp), vals

    def factorise(self, d_lin: np.ndarray, cone_blocks: np.ndarray) -> None:
        """LU of the system with ``D = G^T diag(d_lin) G`` plus the cones' ``(k, d, d)`` blocks."""
        lapack = _lapack()

        size = self.shape[0] * self.m
        band = self.base.copy()
        if len(d_lin):
            band += np.bincount(self.g_flat, (self.g_prod * d_lin[:, None]).ravel(),
                                minlength=size)
        if len(cone_blocks):
            band += np.bincount(self.c_flat, cone_blocks.ravel(), minlength=size)
        self.band = band.reshape(self.shape)
        work = band.reshape(self.shape).copy()
        work.flat[self.nu_diag] -= self.delta
        lu, piv, info = lapack.dgbtrf(work, self.kl, self.ku, overwrite_ab=1)
        if info != 0 or not np.isfinite(lu).all():
            raise BandedKKTError(f"the Newton system is singular (LAPACK dgbtrf info {info})")
        self.lu, self.piv = lu, piv

    def solve(self, r_y: np.ndarray, r_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(dy, dnu)`` for the right-hand sides of the ``y`` and equality rows, refined
        (one column each, or a matrix of columns)."""
        lapack = _lapack()

        b = np.zeros((self.m,) + r_y.shape[1:])
        b[self.place[: self.N]] = r_y
        b[self.place[self.N + self.R:]] = r_e
        x, _ = lapack.dgbtrs(self.lu, self.kl, self.ku, b, self.piv)
        size = max(float(np.abs(b).max()), 1e-300)
        for _ in range(REFINE if self.me else 0):
            res = b - self.matvec(x)
            if float(np.abs(res).max()) <= 1e-15 * size:
                break
            x = x + lapack.dgbtrs(self.lu, self.kl, self.ku, res, self.piv)[0]
        if not np.isfinite(x).all():
            raise BandedKKTError("the Newton system's solution is not finite")
        return x[self.place[: self.N]], x[self.place[self.N + self.R:]]

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """The unregularised system times ``x`` (from its band)."""
        out = np.zeros(x.shape)
        m, off = self.m, self.kl + self.ku
        band: np.ndarray = self.band  # type: ignore[assignment]
        for r in range(self.kl, self.shape[0]):
            o = r - off  # i - j
            lo, hi = max(0, -o), min(m, m - o)
            coef = band[r, lo:hi]
            out[lo + o:hi + o] += coef[:, None] * x[lo:hi] if x.ndim == 2 else coef * x[lo:hi]
        return out


def _anchor(rows: Rows) -> np.ndarray:
    return np.zeros(0, np.intp) if rows.anchor is None else np.asarray(rows.anchor, np.intp)


def _pairs(cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (a, b) pair of the entries of each row: two ``(m, w * w)`` index arrays."""
    m, w = cols.shape if cols.ndim == 2 else (0, 0)
    if not m:
        return np.zeros((0, 0), np.intp), np.zeros((0, 0), np.intp)
    gi = np.repeat(cols, w, axis=1)
    gj = np.tile(cols, (1, w))
    return gi.astype(np.intp), gj.astype(np.intp)


# Second-order cone algebra on stacks ``(k, p)`` of cone vectors (CVXOPT's notation).

def _jnorm2(u: np.ndarray) -> np.ndarray:
    """``u0^2 - ||u1||^2`` of every cone vector (factored: no cancellation near the boundary)."""
    r = np.sqrt(np.einsum("ij,ij->i", u[:, 1:], u[:, 1:]))
    return (u[:, 0] - r) * (u[:, 0] + r)


def _circ(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The Jordan product ``u o v = (u . v, u0 v1 + v0 u1)``."""
    out = np.empty_like(u)
    out[:, 0] = np.einsum("ij,ij->i", u, v)
    out[:, 1:] = u[:, :1] * v[:, 1:] + v[:, :1] * u[:, 1:]
    return out


def _circ_solve(lam: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``u`` with ``lam o u = v`` (``lam`` inside the cone)."""
    out = np.empty_like(v)
    l0, l1 = lam[:, 0], lam[:, 1:]
    out[:, 0] = (l0 * v[:, 0] - np.einsum("ij,ij->i", l1, v[:, 1:])) / _jnorm2(lam)
    out[:, 1:] = (v[:, 1:] - out[:, :1] * l1) / l0[:, None]
    return out


def _nt_scaling(s: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Nesterov-Todd scaling ``W`` and ``W^{-1}`` ``(k, p, p)`` with ``W z = W^{-1} s``.

    ``W = beta [[w0, w1^T], [w1, I + w1 w1^T / (1 + w0)]]`` with ``w`` the
    normalised scaling point (Vandenberghe 2010, section 4.2).
    """
    k, p = s.shape
    W = np.empty((k, p, p))
    Winv = np.empty((k, p, p))
    eye = np.eye(p - 1)
    for j in range(k):
        sj, zj = s[j], z[j]
        ss = math.sqrt(float(_jnorm2(sj[None])[0]))
        zz = math.sqrt(float(_jnorm2(zj[None])[0]))
        sn, zn = sj / ss, zj / zz
        gamma = math.sqrt(0.5 * (1.0 + float(sn @ zn)))
        w = sn.copy()
        w[0] += zn[0]
        w[1:] -= zn[1:]
        w /= 2.0 * gamma
        beta = math.sqrt(ss / zz)
        block = eye + np.outer(w[1:], w[1:]) / (1.0 + w[0])
        W[j, 0, 0] = Winv[j, 0, 0] = w[0]
        W[j, 0, 1:] = W[j, 1:, 0] = w[1:]
        Winv[j, 0, 1:] = Winv[j, 1:, 0] = -w[1:]
        W[j, 1:, 1:] = Winv[j, 1:, 1:] = block
        W[j] *= beta
        Winv[j] /= beta
    return W, Winv


def _cone_step(u: np.ndarray, du: np.ndarray) -> float:
    """The largest ``t`` (up to inf) with ``u + t du`` in every cone (``u`` inside).

    The first positive root of ``f(t) = (u0 + t du0)^2 - ||u1 + t du1||^2``
    (``f(0) > 0``), or where ``u0 + t du0`` reaches 0, in closed form (the
    cones are few: plain floats).
    """
    best = math.inf
    for ur, dr in zip(u.tolist(), du.tolist(), strict=True):
        u0, d0 = ur[0], dr[0]
        a = d0 * d0 - sum(x * x for x in dr[1:])
        b = 2.0 * (u0 * d0 - sum(x * y for x, y in zip(ur[1:], dr[1:], strict=True)))
        r = math.sqrt(sum(x * x for x in ur[1:]))
        c = (u0 - r) * (u0 + r)
        disc = b * b - 4.0 * a * c
        if d0 < 0:
            best = min(best, -u0 / d0)
        if disc < 0:
            continue
        qv = -0.5 * (b + math.copysign(math.sqrt(disc), b))
        for root in (qv / a if a != 0 else math.inf, c / qv if qv != 0 else math.inf):
            if root > 0:
                best = min(best, root)
    return best


def _lin_step(u: np.ndarray, du: np.ndarray) -> float:
    """The largest ``t`` with ``u + t du >= 0`` (``u > 0``)."""
    neg = du < 0
    return float(np.min(-u[neg] / du[neg])) if neg.any() else np.inf


@dataclasses.dataclass
class Point:
    """An iterate: primal ``y``, equality multipliers ``nu``, slacks and duals of the
    linear rows (``sl``, ``zl``) and of the cones (``sc``, ``zc``, ``(k, p)``)."""

    y: np.ndarray
    nu: np.ndarray
    sl: np.ndarray
    zl: np.ndarray
    sc: np.ndarray
    zc: np.ndarray

    def moved(self, step: Point, t: float) -> Point:
        return Point(self.y + t * step.y, self.nu + t * step.nu, self.sl + t * step.sl,
                     self.zl + t * step.zl, self.sc + t * step.sc, self.zc + t * step.zc)

    def finite(self) -> bool:
        return all(np.isfinite(v).all() for v in (self.y, self.nu, self.sl, self.zl, self.sc,
                                                   self.zc))


@dataclasses.dataclass
class Result:
    """The optimum (``point``), iterations and status (``Solved`` or why it stopped)."""

    point: Point
    iterations: int
    status: str


class _Scaling:
    """The Nesterov-Todd scaling at one iterate: ``lam = W z = W^{-1} s`` per block."""

    def __init__(self, x: Point):
        self.wl = np.sqrt(x.sl / x.zl)
        self.laml = np.sqrt(x.sl * x.zl)
        self.W: np.ndarray
        self.Winv: np.ndarray
        self.W, self.Winv = _nt_scaling(x.sc, x.zc) if len(x.sc) else (
            np.zeros((0, 1, 1)), np.zeros((0, 1, 1)))
        self.lamc = np.einsum("kij,kj->ki", self.W, x.zc)

    def cone_blocks(self) -> np.ndarray:
        """``W^{-2}`` restricted to the cones' vector parts: their Newton blocks."""
        return np.einsum("kij,kjl->kil", self.Winv, self.Winv)[:, 1:, 1:]


def _residuals(qp: ConeQP, x: Point):
    """``(r_x, r_e, r_l, r_c)``: stationarity, equalities, linear rows, cones; and the
    size of the terms each is made of ``(dual, primal)``."""
    N = qp.size
    terms = [qp.gradient(x.y), qp.E.transpose(x.nu, N), qp.G.transpose(x.zl, N)]
    if len(x.zc):
        terms.append(-np.bincount(qp.cones.ravel(), x.zc[:, 1:].ravel(), minlength=N))
    r_x = sum(terms[1:], terms[0])
    ey, gy = qp.E.apply(x.y), qp.G.apply(x.y)
    r_e = ey - qp.E.rhs
    r_l = gy + x.sl - qp.G.rhs
    r_c = x.sc - qp.hc
    if len(r_c):
        r_c[:, 1:] -= x.y[qp.cones]
    dual = max(float(np.abs(t).max(initial=0.0)) for t in terms)
    primal = max(float(np.abs(t).max(initial=0.0)) for t in (ey, gy, qp.E.rhs, qp.G.rhs, qp.hc))
    return (r_x, r_e, r_l, r_c), (dual, primal)


def _newton(qp: ConeQP, kkt: NewtonSystem | NormalSystem, sc: _Scaling, rhs) -> Point:
    """The direction for right-hand sides ``(rx, re, rl, rc, rsl, rsc)``.

    Solves ``H dy + E^T dnu + G^T dz = rx``, ``E dy = re``, ``G dy + ds = rz``,
    ``lam o (W^{-1} ds + W dz) = rs``: with ``t = lam o^{-1} rs`` the reduced
    system has the right-hand side ``rx + G^T (W^{-2} rz - W^{-1} t)``, then
    ``dz = W^{-2} (G dy - rz) + W^{-1} t`` and ``ds = rz - G dy`` (equal to
    ``W (t - W dz)``, computed without its cancellation near the boundary).
    """
    rx, re, rl, rc, rsl, rsc = rhs
    N = qp.size
    tl = rsl / sc.laml
    ul = (rl / sc.wl - tl) / sc.wl              # W^{-2} rz - W^{-1} t
    r_y = rx + qp.G.transpose(ul, N)
    if len(rc):
        tc = _circ_solve(sc.lamc, rsc)
        Winv2 = np.einsum("kij,kjl->kil", sc.Winv, sc.Winv)
        uc = np.einsum("kij,kj->ki", Winv2, rc) - np.einsum("kij,kj->ki", sc.Winv, tc)
        r_y -= np.bincount(qp.cones.ravel(), uc[:, 1:].ravel(), minlength=N)
    dy, dnu = kkt.solve(r_y, re)
    gdy_l = qp.G.apply(dy)
    dzl = (gdy_l - rl) / sc.wl**2 + tl / sc.wl
    dsl = rl - gdy_l                            # = W (t - W dz), without cancellation
    if not len(rc):
        empty = np.zeros((0, qp.hc.shape[1] if qp.hc.ndim == 2 else 1))
        return Point(dy, dnu, dsl, dzl, empty, empty)
    gdy = np.zeros_like(rc)
    gdy[:, 1:] = -dy[qp.cones]
    dzc = np.einsum("kij,kj->ki", Winv2, gdy - rc) + np.einsum("kij,kj->ki", sc.Winv, tc)
    dsc = rc - gdy
    return Point(dy, dnu, dsl, dzl, dsc, dzc)


def _start(qp: ConeQP, kkt: NewtonSystem | NormalSystem) -> Point:
    """CVXOPT's starting point: the Newton system with ``W = I``, slacks shifted inside.

    Solves ``H y + E^T nu + G^T z = -q_lin``, ``E y = e``, ``G y - z = h``
    (``s = -z``), then moves ``s`` and ``z`` into the cones' interiors.
    """
    N, k = qp.size, len(qp.hc)
    p = qp.hc.shape[1] if k else 1
    kkt.factorise(np.ones(len(qp.G)), np.tile(np.eye(p - 1), (k, 1, 1)) if k else np.zeros(0))
    g0 = qp.gradient(np.zeros(N))
    r_y = -g0 + qp.G.transpose(qp.G.rhs, N)
    if k:
        r_y -= np.bincount(qp.cones.ravel(), qp.hc[:, 1:].ravel(), minlength=N)
    y, nu = kkt.solve(r_y, qp.E.rhs)
    zl = qp.G.apply(y) - qp.G.rhs
    zc = -qp.hc.copy() if k else np.zeros((0, p))
    if k:
        zc[:, 1:] -= y[qp.cones]
    sl, sc = _inside(-zl, -zc)
    zl, zc = _inside(zl, zc)
    return Point(y, nu, sl, zl, sc, zc)


def _inside(ul: np.ndarray, uc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``u`` shifted by ``(1 + a) e`` when ``a = -min eig(u) >= 0``, else unchanged."""
    eig = np.concatenate([ul, uc[:, 0] - np.linalg.norm(uc[:, 1:], axis=1)]) if len(uc) else ul
    a = -float(eig.min()) if len(eig) else -1.0
    if a < 0:
        return ul, uc
    uc = uc.copy()
    if len(uc):
        uc[:, 0] += 1.0 + a
    return ul + 1.0 + a, uc


def _gap(x: Point) -> float:
    return float(x.sl @ x.zl) + float(np.sum(x.sc * x.zc))


def _converged(qp: ConeQP, x: Point, res, sizes) -> bool:
    """Feasible to ``FEAS_TOL`` and the gap below ``GAP_TOL`` of the objective, each
    relative to the size of the terms (as Clarabel measures them).

    The stationarity residual has a rounding floor of about ``eps |M^T| |M| |y|``
    (a change of ``y`` in its last bit moves ``M^T M y`` by that much: for the
    Laplacian ``||M||^2 ~ g^3``); at that floor it counts as met.
    """
    r_x, r_e, r_l, r_c = res
    pres = max((float(np.abs(r).max()) for r in (r_e, r_l, r_c) if r.size), default=0.0)
    if pres > FEAS_TOL * (1.0 + sizes[1]) or _gap(x) > GAP_TOL * max(1.0, abs(qp.value(x.y))):
        return False
    dres = float(np.abs(r_x).max(initial=0.0))
    if dres <= FEAS_TOL * (1.0 + sizes[0]):
        return True
    absM = np.abs(qp.M.vals)
    terms = np.einsum("ij,ij->i", absM, np.abs(x.y)[qp.M.cols]) + np.abs(qp.M.rhs)
    rounding = np.bincount(qp.M.cols.ravel(), (absM * terms[:, None]).ravel(),
                           minlength=qp.size)
    return bool(dres <= 10.0 * np.finfo(float).eps * float(rounding.max(initial=0.0)))


def solve(qp: ConeQP) -> Result:
    """The optimum by Mehrotra's predictor-corrector (see the module docstring).

    The normal equations first where :attr:`ConeQP.normal` allows them, the
    augmented system when they fail. Raises :class:`BandedKKTError` when a
    Newton system cannot be factorised; a result whose status is not
    ``Solved`` says why the iteration stopped (iteration limit, a vanishing
    step, diverging multipliers: an infeasible or ill-posed problem).
    """
    if qp.normal and not len(qp.E):
        try:
            result = _iterate(qp, NormalSystem(qp))
        except BandedKKTError:
            result = None
        if result is not None and result.status == "Solved":
            return result
    return _iterate(qp, NewtonSystem(qp))


def _iterate(qp: ConeQP, kkt: NewtonSystem | NormalSystem) -> Result:
    """Mehrotra's iteration on the Newton systems ``kkt``."""
    x = _start(qp, kkt)
    degree = len(x.sl) + len(x.sc)
    for iteration in range(1, MAX_ITERATIONS + 1):
        res, sizes = _residuals(qp, x)
        if _converged(qp, x, res, sizes) or degree == 0 and iteration > 1:
            return Result(x, iteration - 1, "Solved")
        sc = _Scaling(x)
        # Early directions need no refinement: the residuals are recomputed exactly.
        kkt.refining = _gap(x) <= REFINE_GAP * max(1.0, abs(qp.value(x.y)))
        try:
            kkt.factorise(x.zl / x.sl, sc.cone_blocks())
            step = _mehrotra(qp, kkt, sc, x, res, degree)
        except BandedKKTError:
            return Result(x, iteration, "Singular")
        if step is None:
            return Result(x, iteration, "Stalled")
        x = step
        if not x.finite():
            return Result(x, iteration, "NotFinite")
        if max(float(np.abs(x.zl).max(initial=0.0)), float(np.abs(x.zc).max(initial=0.0))) > 1e14:
            return Result(x, iteration, "Diverging")
    return Result(x, MAX_ITERATIONS, "MaxIterations")


def _mehrotra(qp: ConeQP, kkt: NewtonSystem | NormalSystem, sc: _Scaling, x: Point, res,
              degree: int):
    """One predictor-corrector step from ``x``; None when the step vanishes."""
    r_x, r_e, r_l, r_c = res
    if degree == 0:
        d = _newton(qp, kkt, sc, (-r_x, -r_e, -r_l, -r_c, sc.laml, sc.lamc))
        return x.moved(d, 1.0)
    lam_sq = _circ(sc.lamc, sc.lamc) if len(sc.lamc) else sc.lamc
    aff = _newton(qp, kkt, sc, (-r_x, -r_e, -r_l, -r_c, -sc.laml**2, -lam_sq))
    t_aff = min(1.0, _max_step(x, aff))
    mu = _gap(x) / degree
    sigma = min(1.0, max(0.0, _gap(x.moved(aff, t_aff)) / _gap(x))) ** 3
    # Mehrotra's second-order term (W^{-1} ds_aff) o (W dz_aff).
    corr_l = aff.sl * aff.zl
    rsl = -sc.laml**2 - corr_l + sigma * mu
    rsc = -lam_sq
    if len(rsc):
        ds_t = np.einsum("kij,kj->ki", sc.Winv, aff.sc)
        dz_t = np.einsum("kij,kj->ki", sc.W, aff.zc)
        rsc = rsc - _circ(ds_t, dz_t)
        rsc[:, 0] += sigma * mu
    d = _newton(qp, kkt, sc, (-r_x, -r_e, -r_l, -r_c, rsl, rsc))
    t = min(1.0, 0.99 * _max_step(x, d))
    for _ in range(30):
        if not t > 1e-12:
            return None
        new = x.moved(d, t)
        if _interior(new):
            return new
        t *= 0.5  # the boundary step was computed with rounding: back off
    return None


def _interior(x: Point) -> bool:
    """Every slack and dual strictly inside its cone."""
    cones_in = all(float(np.min(u[:, 0])) > 0 and float(np.min(_jnorm2(u))) > 0
                   for u in (x.sc, x.zc) if len(u))
    return cones_in and bool(np.all(x.sl > 0) and np.all(x.zl > 0))


def _max_step(x: Point, d: Point) -> float:
    """The largest step keeping every slack and dual in its cone."""
    return min(_lin_step(x.sl, d.sl), _lin_step(x.zl, d.zl), _cone_step(x.sc, d.sc),
               _cone_step(x.zc, d.zc))


def _normal_base(qp: ConeQP, place: np.ndarray):
    """The lower band entries of ``M^T M + Q``: ``(offsets, columns, values, width)``."""
    if qp.cache is not None and "normal" in qp.cache:
        return qp.cache["normal"]
    mi, mj = _pairs(qp.M.cols)
    mv = (qp.M.vals[:, :, None] * qp.M.vals[:, None, :]).reshape(mi.shape)
    qr, qc, qv = qp.Q
    rows = place[np.concatenate([mi.ravel(), qr])]
    cols = place[np.concatenate([mj.ravel(), qc])]
    vals = np.concatenate([mv.ravel(), qv])
    lower = rows >= cols
    found = (rows[lower] - cols[lower], cols[lower], vals[lower],
             int(np.max(np.abs(rows - cols), initial=0)))
    if qp.cache is not None:
        qp.cache["normal"] = found
    return found


class NormalSystem:
    """The Newton system as normal equations ``(M^T M + Q + D) dy = r``, banded Cholesky.

    Four times smaller and symmetric positive definite, so LAPACK's banded
    Cholesky (``dpbtrf``) factorises it several times faster than the
    augmented system's LU; but ``M^T M`` squares the condition number of
    ``M``, so it is used only where ``eps * cond(M)^2`` is small
    (:attr:`ConeQP.normal`), with iterative refinement against the
    unsquared operator (products with ``M`` and ``M^T``). No equality rows.
    """

    def __init__(self, qp: ConeQP):
        self.qp, self.N = qp, qp.size
        order = np.argsort(qp.pos * (self.N + 1) + np.arange(self.N), kind="stable")
        self.order = order
        self.place = np.empty(self.N, dtype=np.intp)
        self.place[order] = np.arange(self.N)
        fixed = _normal_base(qp, self.place)
        gi, gj = _pairs(qp.G.cols)
        ci, cj = _pairs(qp.cones)
        rows = self.place[np.concatenate([gi.ravel(), ci.ravel()])]
        cols = self.place[np.concatenate([gj.ravel(), cj.ravel()])]
        self.kd = int(max(np.max(np.abs(rows - cols), initial=0), fixed[3], 1))
        if self.kd > MAX_BAND:
            raise BandedKKTError(f"the normal equations are not banded (width {self.kd})")
        lower = rows >= cols
        flat = (rows - cols) * self.N + cols
        size = (self.kd + 1) * self.N
        self.base = np.bincount(fixed[0] * self.N + fixed[1], fixed[2], minlength=size)
        k1 = gi.size
        self.g_keep, self.c_keep = lower[:k1], lower[k1:]
        self.g_flat, self.c_flat = flat[:k1][self.g_keep], flat[k1:][self.c_keep]
        width = qp.G.vals.shape[1] if qp.G.vals.ndim == 2 else 0
        self.g_prod = (qp.G.vals[:, :, None] * qp.G.vals[:, None, :]).reshape(
            len(qp.G), width * width)
        self.chol = None
        #: Refine the solves (the iteration turns it on as it nears the optimum).
        self.refining = False
        self.d_lin = np.zeros(0)
        self.blocks = np.zeros(0)

    def factorise(self, d_lin: np.ndarray, cone_blocks: np.ndarray) -> None:
        """Cholesky of ``M^T M + Q + G^T diag(d_lin) G`` plus the cones' blocks."""
        lapack = _lapack()

        size = (self.kd + 1) * self.N
        band = self.base.copy()
        if len(d_lin):
            band += np.bincount(self.g_flat, (self.g_prod * d_lin[:, None]).ravel()[self.g_keep],
                                minlength=size)
        if len(cone_blocks):
            band += np.bincount(self.c_flat, cone_blocks.ravel()[self.c_keep], minlength=size)
        chol, info = lapack.dpbtrf(band.reshape(self.kd + 1, self.N), lower=1, overwrite_ab=1)
        if info != 0:
            raise BandedKKTError(f"the normal equations are not positive definite "
                                 f"(LAPACK dpbtrf info {info})")
        self.chol, self.d_lin, self.blocks = chol, d_lin, cone_blocks

    def operator(self, v: np.ndarray) -> np.ndarray:
        """``(M^T M + Q + D) v`` without forming ``M^T M``."""
        qp = self.qp
        out = qp.M.transpose(qp.M.apply(v), self.N)
        qr, qc, qv = qp.Q
        if len(qv):
            out += np.bincount(qr, qv * v[qc], minlength=self.N)
        if len(self.d_lin):
            out += qp.G.transpose(self.d_lin * qp.G.apply(v), self.N)
        if len(self.blocks):
            bv = np.einsum("kij,kj->ki", self.blocks, v[qp.cones])
            out += np.bincount(qp.cones.ravel(), bv.ravel(), minlength=self.N)
        return out

    def solve(self, r_y: np.ndarray, r_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dy`` for the right-hand side ``r_y``, with iterative refinement."""
        lapack = _lapack()

        def back(r):
            x, _ = lapack.dpbtrs(self.chol, r[self.order], lower=1)
            return x[self.place]

        x = back(r_y)
        size = max(float(np.abs(r_y).max()), 1e-300)
        for _ in range(self.qp.refine if self.refining else 0):
            res = r_y - self.operator(x)
            if float(np.abs(res).max()) <= 1e-14 * size:
                break
            x = x + back(res)
        if not np.isfinite(x).all():
            raise BandedKKTError("the normal equations' solution is not finite")
        return x, np.zeros(0)

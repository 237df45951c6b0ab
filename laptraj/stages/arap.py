"""Shape-preserving post-processing: relaxed ARAP (seed paper IV-C) and SVD ARAP.

The relaxed ARAP objective (eqs 17-21) compares, at every interior sample
``i = 1 .. n-2``, the turning angle between the connection vectors
``c_{i-1} = p_i - p_{i-1}`` and ``c_i = p_{i+1} - p_i`` and the ratio of
their lengths with those of the reference::

    cost = sum_i theta_i^2 + mu * gamma_i^2
    theta_i = phi_ref,i - phi_mod,i                          (eq 19)
    gamma_i = max(r_ref,i / r_mod,i, r_mod,i / r_ref,i) - 1  (eq 20)

with ``phi = atan2(|c_{i-1} ^ c_i|, c_{i-1} . c_i)`` (eq 17, computed without
``arccos``, accurate everywhere) and ``r_i = |c_i| / |c_{i-1}|`` (eq 18).

Methods of :func:`arap`:

``"relaxed"``
    Minimizes eq 21 to convergence by Levenberg-Marquardt. The residuals are
    ``theta_i`` and ``sqrt(mu) * sign(l) * (exp(|l|) - 1)`` with
    ``l = log r_mod - log r_ref``: the same squares as eq 20, but smooth
    (eq 20 itself has a ``|x|``-like kink at zero on which Gauss-Newton
    stalls). Each residual touches three consecutive samples, so the
    Gauss-Newton matrix is block pentadiagonal and every damped step is one
    banded Cholesky solve: O(n d^3) per iteration. Near the minimum (2-D)
    the second-order terms are added (Newton), which are just as banded.
    In d >= 3 the descent is restricted to each sample's bending plane (the
    paper's search space; Gauss-Newton only), see :func:`_relaxed_two_paths`.
``"relaxed-fast"``
    The paper's approximation (search space restricted per sample, active
    samples only, a gradient threshold): see :func:`_relaxed_fast`.
``"svd"``
    The classic as-rigid-as-possible local/global iteration (Sorkine and
    Alexa) on the polyline: a rotation per sample fitted by SVD to the
    reference edges around it, then a Laplacian solve for the positions.

Local minima
------------
The angle of eq 17 is unsigned, so in 2-D a turn mirrored at the incoming
segment costs nothing: wherever the needed angle change is comparable with
the reference's own turn (densely sampled curves turn by a few milliradians
per sample), each sample has two branches separated by a ridge at zero
turn, and eq 21 has many local minima. On the 30 LASA shapes with a
compressing edit, descents that differ only in their damping schedule end
in minima up to 45x apart. The exact solver therefore descends twice in
2-D (directly, and via the smooth signed-angle version of eq 21) and keeps
the better result; it finds a local minimum, not a certified global one.

Degenerate geometry
-------------------
A segment is *degenerate* when its length is at most
``DEGENERATE_FRACTION`` (1e-12) times the total length of the reference.
The angle and ratio terms of every interior sample next to a degenerate
*reference* segment are left out of the cost and of the solvers alike
(a duplicate sample has no direction or length ratio to preserve). In the
modified trajectory, segment lengths are floored at the same threshold, so
the ratio term of a collapsed segment is large but finite and its angle is
taken as 0. Nothing here returns NaN.

Internally, per-term vectors are stored component-major, shape ``(d, m)``:
numpy is an order of magnitude faster on long contiguous rows than on
``(m, 2)`` arrays.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.linalg import lapack

from laptraj.errors import ConstraintError, InputError, SolverError
from laptraj.stages.base import EditState, Param, Stage

METHODS = ("relaxed", "relaxed-fast", "svd")

#: Segments at most this fraction of the reference's length are degenerate.
DEGENERATE_FRACTION = 1e-12

#: Below this sine of the turning angle (d >= 3) the bending direction of the
#: modified trajectory is numerically undefined and a fallback is used.
COLLINEAR_SINE = 1e-8

#: relaxed: switch from Gauss-Newton to Newton steps (2-D) once an accepted
#: step lowers the cost by less than this fraction.
NEWTON_SWITCH = 1e-2

#: relaxed, 2-D: tolerance of the signed-angle stepping stone.
SIGNED_TOLERANCE = 1e-3

#: relaxed-fast: a sample whose gradient, measured as the square root of its
#: predicted cost decrease ``sqrt(sum g^2 / diag(J^T J))``, is below this
#: fraction of the largest one gets no gradient (is not updated).
FAST_GRADIENT_THRESHOLD = 1e-12

#: relaxed-fast: a sample counts as moved when its step exceeds this fraction
#: of its local segment length; only moved samples and their neighbours are
#: updated in the next step.
FAST_STEP_THRESHOLD = 1e-3

#: relaxed: a run of this many accepted steps each lowering the cost by at
#: most STALL_DECREASE (relative) counts as converged.
STALL_DECREASE = 1e-6
STALL_ITERATIONS = 5

#: relaxed: above this many samples, solve coarse to fine (2-D; d >= 3).
MULTILEVEL_SIZE = 3000
MULTILEVEL_SIZE_PLANES = 200
COARSENING = 8

_DAMPING0 = 1e-9  # initial damping, relative to the Gauss-Newton diagonal
_SHRINK = 0.1  # strongest damping decrease after a very good step (Nielsen)
_MAX_DAMPING = 1e20


# ---------------------------------------------------------------- geometry


def _as_points(points, name: str, min_dim: int = 2) -> np.ndarray:
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] < min_dim:
        raise InputError(
            f"Expected `{name}` with shape (n, d), d >= {min_dim}, got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise InputError(f"`{name}` contains non-finite values")
    return array


def _degenerate_length(reference: np.ndarray) -> float:
    """The length at or below which a segment counts as degenerate."""
    total = float(np.sum(np.sqrt(np.sum(np.diff(reference, axis=0) ** 2, axis=1))))
    return max(DEGENERATE_FRACTION * total, np.finfo(float).tiny)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise dot products of (d, m) arrays."""
    out = a[0] * b[0]
    for c in range(1, len(a)):
        out += a[c] * b[c]
    return out


@dataclasses.dataclass(frozen=True)
class _Edges:
    """Connection vectors ``c_i`` (n-1 of them), as unit vectors and lengths."""

    units: np.ndarray  # (d, n-1), zero columns for degenerate segments
    lengths: np.ndarray  # (n-1,), floored at the degenerate length
    degenerate: np.ndarray  # (n-1,) bool


def _edges(columns: np.ndarray, tol: float) -> _Edges:
    """Edges of a trajectory given component-major, shape (d, n)."""
    c = columns[:, 1:] - columns[:, :-1]
    raw = np.sqrt(_dot(c, c))
    degenerate = raw <= tol
    lengths = np.maximum(raw, tol)
    units = c / lengths
    if degenerate.any():
        units[:, degenerate] = 0.0
    return _Edges(units, lengths, degenerate)


def _turning(ua: np.ndarray, ub: np.ndarray):
    """cos, sin and angle between unit vectors (columns), plus a side indicator.

    ``side`` is the 2-D cross product (signed sine) when d == 2, else the
    component of ``ub`` perpendicular to ``ua``, shape (d, m), whose norm is
    the sine. Both use normalized vectors, which keeps the sine accurate to
    ~1e-16 absolute everywhere (the Lagrange identity on raw vectors would
    cancel catastrophically at small angles).
    """
    cos = _dot(ua, ub)
    if len(ua) == 2:
        side = ua[0] * ub[1] - ua[1] * ub[0]
        sin = np.abs(side)
    else:
        side = ub - cos * ua
        sin = np.sqrt(_dot(side, side))
    return cos, sin, np.arctan2(sin, cos), side


def _columns(points: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(points.T)


def segment_angles(points) -> np.ndarray:
    """Turning angle at every interior sample (eq 17), in radians.

    Parameters
    ----------
    points : array-like, shape (n, d)
        A trajectory, d >= 2.

    Returns
    -------
    ndarray, shape (max(n-2, 0),)
        ``atan2(|c_{i-1} ^ c_i|, c_{i-1} . c_i)`` in ``[0, pi]``; NaN where
        one of the two segments is degenerate (see the module docstring).
    """
    points = _as_points(points, "points")
    if len(points) < 3:
        return np.zeros(0)
    edges = _edges(_columns(points), _degenerate_length(points))
    _, _, phi, _ = _turning(edges.units[:, :-1], edges.units[:, 1:])
    return np.where(edges.degenerate[:-1] | edges.degenerate[1:], np.nan, phi)


def length_ratios(points) -> np.ndarray:
    """Ratio of consecutive segment lengths ``|c_i| / |c_{i-1}|`` (eq 18).

    Parameters
    ----------
    points : array-like, shape (n, d)
        A trajectory, d >= 2.

    Returns
    -------
    ndarray, shape (max(n-2, 0),)
        NaN where one of the two segments is degenerate.
    """
    points = _as_points(points, "points")
    if len(points) < 3:
        return np.zeros(0)
    edges = _edges(_columns(points), _degenerate_length(points))
    ratios = edges.lengths[1:] / edges.lengths[:-1]
    return np.where(edges.degenerate[:-1] | edges.degenerate[1:], np.nan, ratios)


# ------------------------------------------------------ the relaxed objective


@dataclasses.dataclass(frozen=True)
class _Terms:
    """What the terms of eq 21 need from the reference, one entry per term.

    With ``signed`` (d == 2 only, the exact solver's stepping stone) ``phi``
    holds signed turning angles and the angle residual is their wrapped
    difference: a smooth objective without mirror branches.
    """

    tol: float
    phi: np.ndarray  # (m,) reference turning angles
    dlog: np.ndarray  # (m,) log of the reference length ratios
    active: np.ndarray  # (m,) bool: term kept (no degenerate reference segment)
    side: np.ndarray  # (m,) d == 2: sign of the reference's turn (+1 if straight)
    bend: np.ndarray  # (d, m) d >= 3: unit bending direction of the reference, or 0
    signed: bool = False


def _reference_terms(reference: np.ndarray, signed: bool = False) -> _Terms:
    tol = _degenerate_length(reference)
    edges = _edges(_columns(reference), tol)
    ua, ub = edges.units[:, :-1], edges.units[:, 1:]
    cos, sin, phi, side = _turning(ua, ub)
    logs = np.log(edges.lengths)
    active = ~(edges.degenerate[:-1] | edges.degenerate[1:])
    d = reference.shape[1]
    if d == 2:
        sign = np.where(side < 0, -1.0, 1.0)
        bend = np.zeros((d, len(phi)))
        if signed:
            phi = np.arctan2(side, cos)
    else:
        sign = np.ones(len(phi))
        ok = sin > COLLINEAR_SINE
        bend = np.where(ok, side / np.where(ok, sin, 1.0), 0.0)
    return _Terms(tol, phi, logs[1:] - logs[:-1], active, sign, bend, signed and d == 2)


def _residuals(ua, la, ub, lb, terms: _Terms, sqrt_mu: float):
    """The two residuals of every term and the pieces their derivatives need.

    Returns ``theta`` (eq 19), ``s = sqrt(mu) sign(l) (exp(|l|) - 1)`` whose
    square is ``mu * gamma^2`` (eq 20), and ``(cos, sin, side, l, |l|)``.
    """
    cos, sin, phi, side = _turning(ua, ub)
    if terms.signed:
        theta = np.remainder(terms.phi - np.arctan2(side, cos) + np.pi, 2 * np.pi) - np.pi
    else:
        theta = terms.phi - phi
    dl = np.log(lb / la) - terms.dlog
    # |l| is capped only to keep exp finite; such a term is astronomically large anyway.
    mag = np.minimum(np.abs(dl), 700.0)
    theta = np.where(terms.active, theta, 0.0)
    s = np.where(terms.active, sqrt_mu * np.copysign(np.expm1(mag), dl), 0.0)
    return theta, s, (cos, sin, side, dl, mag)


def _bend_directions(ua, sin, side, terms: _Terms) -> np.ndarray:
    """Unit vectors ``w`` (d, m) perpendicular to ``ua``, toward which ``ub`` turns.

    Where the segments are (numerically) collinear or opposite, the unsigned
    angle has a cone-shaped kink and ``w`` is undefined; there the direction
    in which the reference turns is used (projected), or any perpendicular
    if the reference is straight too. Any choice is a valid one-sided
    derivative, and steps are accepted only if the true cost decreases. In
    2-D the sign of the exact cross product decides, so only exact
    collinearity needs the fallback.
    """
    if len(ua) == 2:
        if terms.signed:
            return np.stack((-ua[1], ua[0]))
        sign = np.where(side > 0, 1.0, np.where(side < 0, -1.0, terms.side))
        return np.stack((-sign * ua[1], sign * ua[0]))
    ok = sin > COLLINEAR_SINE
    w = side / np.where(ok, sin, 1.0)
    bad = np.flatnonzero(~ok)
    if bad.size:
        w[:, bad] = _perpendicular(ua[:, bad], terms.bend[:, bad])
    return w


def _perpendicular(u: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """Unit vectors (d, k) perpendicular to the columns of ``u``, close to ``hint``."""
    w = hint - _dot(hint, u) * u
    norm = np.sqrt(_dot(w, w))
    weak = np.flatnonzero(norm < 0.5)
    if weak.size:
        axis = np.zeros((len(u), weak.size))
        axis[np.argmin(np.abs(u[:, weak]), axis=0), np.arange(weak.size)] = 1.0
        uw = u[:, weak]
        w[:, weak] = axis - _dot(axis, uw) * uw
        norm[weak] = np.sqrt(_dot(w[:, weak], w[:, weak]))
    return w / np.maximum(norm, 1e-300)


@dataclasses.dataclass(frozen=True)
class _Linearization:
    """Residuals of all terms and their derivatives, component-major.

    ``r`` (2, m): the residuals. ``x`` and ``y`` (R, d, m): gradients of the
    residual rows with respect to ``a = c_{i-1}`` and ``b = c_i``; with
    respect to the samples ``(p_{i-1}, p_i, p_{i+1})`` they are
    ``(-x, x - y, y)``. With second-order terms (2-D Newton) a third row
    holds a PSD pseudo-residual (value 0), and ``haa``, ``hbb`` (d, d, m)
    the rest of ``sum_k r_k grad^2 r_k``, acting on ``a`` and on ``b`` (in
    2-D there is no ``a``-``b`` coupling).
    """

    r: np.ndarray
    x: np.ndarray
    y: np.ndarray
    haa: np.ndarray | None = None
    hbb: np.ndarray | None = None


def _linearize(edges: _Edges, terms: _Terms, sqrt_mu: float, second_order: bool = False):
    ua, ub = edges.units[:, :-1], edges.units[:, 1:]
    la, lb = edges.lengths[:-1], edges.lengths[1:]
    theta, s, (cos, sin, side, dl, mag) = _residuals(ua, la, ub, lb, terms, sqrt_mu)
    w = _bend_directions(ua, sin, side, terms)
    # d phi / d a = -w / |a|;  d phi / d b = (cos w - sin ua) / |b|;  theta = phi_ref - phi.
    # (In signed 2-D mode w has no sign flip and ``side`` is the signed sine.)
    sine = side if terms.signed else sin
    angle_ok = terms.active & ~edges.degenerate[:-1] & ~edges.degenerate[1:]
    inv_a = np.where(angle_ok, 1.0 / la, 0.0)
    inv_b = np.where(angle_ok, 1.0 / lb, 0.0)
    # d s / d l = sqrt(mu) exp(|l|);  d l / d a = -ua / |a|,  d l / d b = ub / |b|.
    grow = np.exp(mag)
    k = np.where(terms.active, sqrt_mu * grow, 0.0)
    second_order = second_order and len(ua) == 2  # Newton terms: 2-D only
    rows = 3 if second_order else 2
    d, m = ua.shape
    x = np.empty((rows, d, m))
    y = np.empty((rows, d, m))
    np.multiply(w, inv_a, out=x[0])
    np.multiply(sine * ua - cos * w, inv_b, out=y[0])
    np.multiply(ua, -k / la, out=x[1])
    np.multiply(ub, k / lb, out=y[1])
    r = np.stack((theta, s))
    if not second_order:
        return _Linearization(r, x, y)
    # Newton terms sum_k r_k grad^2 r_k. For s = sqrt(mu) f(l):
    # s grad^2 s = mu (e^|l| - 1) e^|l| grad l grad l^T  (PSD: a pseudo-residual row)
    #            + kappa grad^2 l,  kappa = mu sign(l) (e^|l| - 1) e^|l|,
    # with grad^2 log|a| = (I - 2 ua ua^T) / |a|^2 (any d).
    expm1 = grow - 1.0
    kappa = np.where(terms.active, sqrt_mu * sqrt_mu * np.sign(dl) * expm1 * grow, 0.0)
    scale_q = np.sqrt(expm1 / grow)
    np.multiply(x[1], scale_q, out=x[2])
    np.multiply(y[1], scale_q, out=y[2])
    haa = -kappa * _reflector(ua) / (la * la)
    hbb = kappa * _reflector(ub) / (lb * lb)
    # 2-D only (the only caller): phi_s = angle(b) - angle(a) separates, so
    # grad^2 phi_s = +S(ua)/|a|^2 on a and -S(ub)/|b|^2 on b with
    # S(v) = rot(v) v^T + v rot(v)^T; theta = phi_ref - sigma phi_s with
    # sigma = w . rot(ua).
    sigma = ua[0] * w[1] - ua[1] * w[0]
    coef = np.where(angle_ok, theta * sigma, 0.0)
    haa -= coef * _sym_rot(ua) / (la * la)
    hbb += coef * _sym_rot(ub) / (lb * lb)
    return _Linearization(r, x, y, haa, hbb)


def _sym_rot(u: np.ndarray) -> np.ndarray:
    """``S(u) = rot(u) u^T + u rot(u)^T`` for 2-D unit columns, shape (2, 2, m)."""
    c, s = u[0], u[1]
    off = c * c - s * s
    return np.array(((-2 * c * s, off), (off, 2 * c * s)))


def _reflector(u: np.ndarray) -> np.ndarray:
    """``I - 2 u u^T`` for unit columns (d, m), shape (d, d, m)."""
    return np.eye(len(u))[:, :, None] - 2.0 * u[:, None] * u[None]


def _cost_and_edges(columns: np.ndarray, terms: _Terms, sqrt_mu: float):
    edges = _edges(columns, terms.tol)
    theta, s, _ = _residuals(
        edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:], edges.lengths[1:],
        terms, sqrt_mu,
    )
    return float(np.dot(theta, theta) + np.dot(s, s)), edges


def _check_pair(points, reference) -> tuple[np.ndarray, np.ndarray]:
    points = _as_points(points, "points")
    reference = _as_points(reference, "reference")
    if reference.shape != points.shape:
        raise InputError(
            f"Expected `reference` with the shape of `points` {points.shape}, "
            f"got shape {reference.shape}"
        )
    return points, reference


def _check_mu(mu) -> float:
    if isinstance(mu, bool) or not isinstance(mu, (int, float, np.floating, np.integer)):
        raise InputError(f"`mu` must be a number, got {mu!r}")
    mu = float(mu)
    if not (math.isfinite(mu) and mu >= 0):
        raise InputError(f"`mu` must be a finite number >= 0, got {mu!r}")
    return mu


def _deviations(points, reference) -> tuple[np.ndarray, np.ndarray]:
    points, reference = _check_pair(points, reference)
    if len(points) < 3:
        return np.zeros(0), np.zeros(0)
    terms = _reference_terms(reference)
    edges = _edges(_columns(points), terms.tol)
    theta, s, _ = _residuals(
        edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:], edges.lengths[1:],
        terms, 1.0,
    )
    return theta, np.abs(s)


def angle_deviations(points, reference) -> np.ndarray:
    """Angle differences ``theta_i`` of eq 19, reference minus modified.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The modified trajectory, d >= 2.
    reference : array-like, shape (n, d)
        The reference trajectory.

    Returns
    -------
    ndarray, shape (max(n-2, 0),)
        ``theta_i`` in radians; 0 for terms left out (degenerate reference
        segments, see the module docstring).
    """
    return _deviations(points, reference)[0]


def ratio_deviations(points, reference) -> np.ndarray:
    """Relative distance differences ``gamma_i`` of eq 20 (always >= 0).

    Parameters
    ----------
    points : array-like, shape (n, d)
        The modified trajectory, d >= 2.
    reference : array-like, shape (n, d)
        The reference trajectory.

    Returns
    -------
    ndarray, shape (max(n-2, 0),)
        ``max(r_ref / r_mod, r_mod / r_ref) - 1``; 0 for terms left out.
    """
    return _deviations(points, reference)[1]


def arap_cost(points, reference, mu: float = 0.1) -> float:
    """The relaxed ARAP objective, eq 21: ``sum_i theta_i^2 + mu * gamma_i^2``.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The modified trajectory, d >= 2.
    reference : array-like, shape (n, d)
        The (aligned) reference trajectory.
    mu : float
        Weight of the length-ratio terms (>= 0).

    Returns
    -------
    float
        The cost, summed over the interior samples ``i = 1 .. n-2``. Terms
        next to a degenerate reference segment are left out; modified
        segment lengths are floored (module docstring). Finite for finite
        input.

    Raises
    ------
    InputError
        Shapes that differ, d < 2, non-finite values or a bad ``mu``.
    """
    points, reference = _check_pair(points, reference)
    mu = _check_mu(mu)
    if len(points) < 3:
        return 0.0
    terms = _reference_terms(reference)
    return _cost_and_edges(_columns(points), terms, math.sqrt(mu))[0]


# ---------------------------------------------------- banded normal equations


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


def _sample_gradients(lin: _Linearization):
    """Per-sample gradient blocks (R, 3, d, m) and curvature blocks in sample space.

    The curvature ``haa`` on ``a = p_1 - p_0`` and ``hbb`` on ``b = p_2 - p_1``
    becomes the upper (d, d, m) blocks ``M_jl`` of the term's three samples.
    """
    x, y = lin.x, lin.y
    g = np.stack((-x, x - y, y), axis=1)
    if lin.haa is None:
        return g, None
    haa, hbb = lin.haa, lin.hbb
    return g, {(0, 0): haa, (0, 1): -haa, (1, 1): haa + hbb, (1, 2): -hbb, (2, 2): hbb}


@dataclasses.dataclass
class _Report:
    iterations: int = 0
    converged: bool = False
    cost: float = 0.0


class _Damping:
    """Levenberg-Marquardt damping ``lambda D``: Nielsen's update, Moré's scaling.

    ``D`` is the running maximum of the Gauss-Newton diagonal, taken per
    sample (the same for all k coordinates of a sample): invariant to
    rotations and to the segment lengths, and it damps the directions
    Gauss-Newton cannot see (out of the bending plane, d >= 3) as much as
    the others.
    """

    def __init__(self, size: int, k: int):
        self.value, self.growth = _DAMPING0, 2.0
        self.k = k
        self.scale = np.zeros(size // k)
        self.weights = np.zeros(size)

    def rescale(self, diag: np.ndarray) -> None:
        np.maximum(self.scale, diag.reshape(-1, self.k).max(axis=1), out=self.scale)
        floor = 1e-12 * float(self.scale.max()) + 1e-300
        self.weights = np.repeat(np.maximum(self.scale, floor), self.k)

    def accepted(self, rho: float) -> None:
        self.value *= max(_SHRINK, 1.0 - (2.0 * rho - 1.0) ** 3)
        self.growth = 2.0

    def rejected(self) -> None:
        self.value *= self.growth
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


# -------------------------------------------------------- the exact solver


def _levenberg_marquardt(start, terms, system, sqrt_mu, max_iterations, tolerance):
    """Damped (Gauss-)Newton on eq 21, component-major points (d, n).

    Every iteration is one banded Cholesky solve. Gauss-Newton steps are
    used while the cost falls fast; then (2-D) the second-order terms are
    added, which turns the linear convergence of Gauss-Newton on this
    nonzero-residual problem into a quadratic one. A step is taken only if
    the true cost decreases, so the result is never worse than the start.

    Converged: an accepted step lowers the cost by at most ``tolerance``
    (relative); or by at most ``STALL_DECREASE`` in ``STALL_ITERATIONS``
    accepted steps in a row, the rounding-limited crawl of very long
    stretches (condition ~ stretch length^4), where the remaining gain is
    below what the solve can resolve; or no step can lower the cost.
    """
    d, n = start.shape
    points = start.copy()
    cost, edges = _cost_and_edges(points, terms, sqrt_mu)
    report = _Report(cost=cost)
    if cost == 0.0:
        report.converged = True
        return points, report
    damping = _Damping(system.size, system.k)
    second_order = False
    fresh = True
    slow = 0
    while report.iterations < max_iterations:
        if fresh:
            lin = _linearize(edges, terms, sqrt_mu, second_order)
            g, curvature = _sample_gradients(lin)
            band, grad, diag = system.assemble(g, lin.r, curvature)
            damping.rescale(diag)
            fresh = False
        report.iterations += 1
        step, predicted = _damped_step(band, grad, damping, system.u)
        if step is None:
            damping.rejected()
            continue
        trial = points + step.reshape(n, d).T
        trial_cost, trial_edges = _cost_and_edges(trial, terms, sqrt_mu)
        if trial_cost < cost:
            decrease = cost - trial_cost
            damping.accepted(decrease / predicted if predicted > 0 else 0.0)
            points, cost, edges = trial, trial_cost, trial_edges
            fresh = True
            relative = decrease / (cost + decrease)
            slow = slow + 1 if relative <= STALL_DECREASE else 0
            if relative <= tolerance or cost == 0.0 or slow >= STALL_ITERATIONS:
                report.converged = True
                break
            if d == 2 and relative < NEWTON_SWITCH:  # Newton terms exist for 2-D only
                second_order = True
        else:
            if predicted <= 4.0 * np.finfo(float).eps * cost or damping.value > _MAX_DAMPING:
                report.converged = True  # nothing representable left to gain
                break
            damping.rejected()
    report.cost = cost
    return points, report


def _relaxed_exact(start, reference, free, sqrt_mu, max_iterations, tolerance):
    """The exact relaxed ARAP solver; ``start`` and the result are (n, d).

    Long trajectories are solved coarse to fine (:func:`_relaxed_multilevel`),
    others by :func:`_relaxed_two_paths`. In d >= 3 the descents have no
    Newton terms and converge slowly on the smooth modes, so coarse to fine
    starts much earlier (measured on a 1000-sample 3-D GShape edit after 100
    iterations: 2.6e-5 coarse to fine, 4.4e-4 directly).
    """
    limit = MULTILEVEL_SIZE if start.shape[1] == 2 else MULTILEVEL_SIZE_PLANES
    if len(start) > limit and free.any():
        return _relaxed_multilevel(start, reference, free, sqrt_mu, max_iterations, tolerance)
    return _relaxed_two_paths(start, reference, free, sqrt_mu, max_iterations, tolerance)


def _relaxed_multilevel(start, reference, free, sqrt_mu, max_iterations, tolerance):
    """Coarse to fine: solve on every ``COARSENING``-th sample, then refine.

    Between two constrained samples the Gauss-Newton matrix behaves like a
    discrete fourth derivative, so its condition number grows like
    ``(samples per stretch)^4``: at n = 1e5 the slow, smooth modes of a
    damped step are lost to rounding and Levenberg-Marquardt crawls. The
    coarse problem (constrained samples and endpoints always kept) finds
    those modes accurately; its displacement, interpolated by a cubic
    spline in the sample index, starts the descent on the full problem,
    which then only has to fix the well-conditioned detail. The result is
    never worse than ``start``.
    """
    from scipy.interpolate import CubicSpline

    n, d = start.shape
    keep = np.zeros(n, dtype=bool)
    keep[::COARSENING] = True
    keep[-1] = True
    keep[~free] = True
    coarse = np.flatnonzero(keep)
    if 2 * len(coarse) > n:  # mostly constrained samples: coarsening would not shrink it
        return _relaxed_two_paths(start, reference, free, sqrt_mu, max_iterations, tolerance)
    coarse_result, coarse_report = _relaxed_exact(
        start[coarse], reference[coarse], free[coarse], sqrt_mu, max_iterations, tolerance
    )
    shift = CubicSpline(coarse, coarse_result - start[coarse])(np.arange(n))
    guess = start + shift
    guess[~free] = start[~free]
    terms = _reference_terms(reference)
    result, report = _descend(guess, reference, terms, free, sqrt_mu, max_iterations, tolerance)
    report.iterations += coarse_report.iterations
    start_cost = _cost_and_edges(_columns(start), terms, sqrt_mu)[0]
    if report.cost > start_cost:  # the coarse guess led astray: descend from the start
        result, again = _descend(start, reference, terms, free, sqrt_mu, max_iterations,
                                 tolerance)
        again.iterations += report.iterations
        report = again
    return result, report


def _descend(start, reference, terms, free, sqrt_mu, max_iterations, tolerance):
    """One descent on eq 21 from ``start`` (n, d): full space in 2-D, planes in d >= 3."""
    n, d = start.shape
    if d > 2:
        return _relaxed_fast(
            start, reference, free, sqrt_mu, max_iterations, tolerance, paper_rules=False
        )
    system = _NormalEquations(n, d, free)
    result, report = _levenberg_marquardt(
        _columns(start), terms, system, sqrt_mu, max_iterations, tolerance
    )
    return result.T.copy(), report


def _relaxed_two_paths(start, reference, free, sqrt_mu, max_iterations, tolerance):
    """Relaxed ARAP at moderate n; ``start`` and the result are (n, d).

    2-D: descends (a) directly from the start and (b) first on the smooth
    signed-angle version of eq 21 (to ``SIGNED_TOLERANCE``) and then on
    eq 21 itself, and returns the better of the two local minima (see
    "Local minima" in the module docstring).

    d >= 3: the descent restricted to each sample's bending plane (the
    paper's search space, restriction 1 of :func:`_relaxed_fast`, without
    its active-set and threshold rules), Gauss-Newton, to convergence. In
    the full space Gauss-Newton sees no curvature out of the bending plane
    (eq 17's cone: the angle changes only to second order there), so its
    steps explode (measured: the first step on a 3-D GShape edit took the
    cost from 0.08 to 7e3) and Levenberg-Marquardt then crawls; Newton in
    the full space crawls as well. Measured on that edit: 7.0e-4 with the
    paper's rules, 4.4e-4 restricted, 2.6e-5 restricted coarse to fine,
    each after 100 iterations.

    Either way every descent only takes cost-lowering steps, so the result
    is never worse than the start.
    """
    n, d = start.shape
    terms = _reference_terms(reference)
    columns = _columns(start)
    if not free.any():
        cost = _cost_and_edges(columns, terms, sqrt_mu)[0]
        return start.copy(), _Report(converged=True, cost=cost)
    if d > 2:
        return _relaxed_fast(
            start, reference, free, sqrt_mu, max_iterations, tolerance, paper_rules=False
        )
    system = _NormalEquations(n, d, free)
    best, report = _levenberg_marquardt(columns, terms, system, sqrt_mu, max_iterations, tolerance)
    if report.cost > 0.0:
        signed = _reference_terms(reference, signed=True)
        guess, guess_report = _levenberg_marquardt(
            columns, signed, system, sqrt_mu, max_iterations, max(tolerance, SIGNED_TOLERANCE)
        )
        other, other_report = _levenberg_marquardt(
            guess, terms, system, sqrt_mu, max_iterations, tolerance
        )
        total = report.iterations + guess_report.iterations + other_report.iterations
        if other_report.cost < report.cost:
            best, report = other, other_report
        report.iterations = total
    return best.T.copy(), report


# ---------------------------------------------------------- the fast method


def _plane_bases(points: np.ndarray, terms: _Terms) -> np.ndarray:
    """Orthonormal bases (d, 2, n) of the plane of ``c_{i-1}`` and ``c_i`` at each sample.

    ``points`` is component-major (d, n). Endpoints use the plane of their
    interior neighbour. Where the two segments are collinear the plane is
    completed with the reference's bending direction (or any perpendicular),
    as in the exact solver.
    """
    d, n = points.shape
    tol = terms.tol
    center = np.clip(np.arange(n), 1, n - 2)
    a = points[:, center] - points[:, center - 1]
    b = points[:, center + 1] - points[:, center]
    na = np.sqrt(_dot(a, a))
    nb = np.sqrt(_dot(b, b))
    first = np.where(na > tol, a / np.maximum(na, tol), b / np.maximum(nb, tol))
    lost = (na <= tol) & (nb <= tol)  # both segments degenerate
    first[:, lost] = np.eye(d)[:, :1]
    perp = b - _dot(b, first) * first
    norm = np.sqrt(_dot(perp, perp))
    ok = norm > COLLINEAR_SINE * np.maximum(nb, tol)
    second = perp / np.where(ok, norm, 1.0)
    bad = np.flatnonzero(~ok)
    if bad.size:
        second[:, bad] = _perpendicular(first[:, bad], terms.bend[:, center[bad] - 1])
    return np.stack((first, second), axis=1)


def _local_lengths(edges: _Edges) -> np.ndarray:
    """Mean length of the (one or two) segments at each sample, shape (n,)."""
    lengths = edges.lengths
    return np.concatenate((lengths[:1], 0.5 * (lengths[:-1] + lengths[1:]), lengths[-1:]))


def _relaxed_fast(start, reference, free, sqrt_mu, max_iterations, tolerance, paper_rules=True):
    """The paper's relaxed fast ARAP: Gauss-Newton on a restricted search space.

    The three restrictions of seed paper IV-C, applied at every iteration:

    1. each sample moves only in the plane of ``c_{i-1}`` and ``c_i``: 2
       unknowns per sample whatever d (in 2-D no restriction);
    2. only samples that moved in the previous step (by more than
       ``FAST_STEP_THRESHOLD`` of their segment length) and their neighbours
       get a gradient; all others stay put;
    3. a sample whose gradient is below ``FAST_GRADIENT_THRESHOLD`` of the
       largest one is not updated.

    One damped Gauss-Newton descent, without second-order terms, the
    signed stepping stone or coarse-to-fine solving. Measured on LASA: a
    gradient threshold that removes samples while the cost still falls
    freezes the chain's slow global modes (an absolute threshold of 1e-6
    ends at 5-230x the exact cost at the iteration limit; even 1e-8 of the
    largest gradient doubles it on Worm), hence the tiny default. In vectorized form the active set
    does not make an iteration cheaper; the savings are the single descent,
    Gauss-Newton iterations and, for d >= 3, 2 unknowns per sample. The cost
    gap to ``"relaxed"`` is reported by the tests and the benchmark.

    With ``paper_rules=False`` only restriction 1 applies: the exact
    solver's stepping stone in d >= 3.
    """
    n, d = start.shape
    terms = _reference_terms(reference)
    reduce = d > 2
    k = 2 if reduce else d
    system = _NormalEquations(n, k, free)
    points = _columns(start)
    cost, edges = _cost_and_edges(points, terms, sqrt_mu)
    report = _Report(cost=cost)
    if cost == 0.0 or not free.any():
        report.converged = True
        return start.copy(), report
    active = free.copy()
    damping = _Damping(system.size, system.k)
    fresh = True
    slow = 0
    while report.iterations < max_iterations:
        if fresh:
            lin = _linearize(edges, terms, sqrt_mu)
            g, _ = _sample_gradients(lin)
            basis = None
            if reduce:
                basis = _plane_bases(points, terms)
                g = np.stack(
                    [_project(g[:, b], basis[:, :, b : b + n - 2]) for b in range(3)], axis=1
                )
            system.set_free(free)
            _, grad, diag = system.assemble(g, lin.r)
            score = np.sum(grad.reshape(n, k) ** 2 / np.maximum(diag.reshape(n, k), 1e-300), 1)
            updated = free.copy()
            if paper_rules:
                updated &= active & (score > FAST_GRADIENT_THRESHOLD**2 * score.max())
            if not updated.any():
                report.converged = True
                break
            system.set_free(updated)
            band, grad, diag = system.assemble(g, lin.r)
            damping.rescale(diag)
            fresh = False
        report.iterations += 1
        step, predicted = _damped_step(band, grad, damping, system.u)
        if step is None:
            damping.rejected()
            continue
        move = step.reshape(n, k).T
        if reduce:
            move = np.einsum("dkn,kn->dn", basis, move)
        trial = points + move
        trial_cost, trial_edges = _cost_and_edges(trial, terms, sqrt_mu)
        if trial_cost < cost:
            decrease = cost - trial_cost
            damping.accepted(decrease / predicted if predicted > 0 else 0.0)
            points, cost, edges = trial, trial_cost, trial_edges
            fresh = True
            size = np.sqrt(_dot(move, move))
            moved = updated & (size > FAST_STEP_THRESHOLD * _local_lengths(edges))
            active = moved.copy()
            active[1:] |= moved[:-1]
            active[:-1] |= moved[1:]
            relative = decrease / (cost + decrease)
            slow = slow + 1 if relative <= STALL_DECREASE else 0
            if relative <= tolerance or slow >= STALL_ITERATIONS:
                report.converged = True
                break
        else:
            if predicted <= 4.0 * np.finfo(float).eps * cost or damping.value > _MAX_DAMPING:
                report.converged = True
                break
            damping.rejected()
    report.cost = cost
    return points.T.copy(), report


def _project(g: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Gradients (R, d, m) expressed in per-sample plane bases (d, 2, m): (R, 2, m)."""
    return np.einsum("rdm,dkm->rkm", g, basis)



# -------------------------------------------------------------- SVD ARAP


def _fit_rotations(reference_edges: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Per-sample rotations (n, d, d) best mapping reference edges onto edges.

    Sample ``i`` uses its (up to two) incident edges; the rotation maximizes
    ``tr(R S)`` with ``S = sum e_ref e^T`` (Procrustes, reflections fixed).
    """
    cov = np.einsum("ka,kb->kab", reference_edges, edges)
    n = len(edges) + 1
    d = edges.shape[1]
    s = np.zeros((n, d, d))
    s[:-1] += cov
    s[1:] += cov
    if d == 2:
        angle = np.arctan2(s[:, 0, 1] - s[:, 1, 0], s[:, 0, 0] + s[:, 1, 1])
        c, si = np.cos(angle), np.sin(angle)
        return np.stack((np.stack((c, -si), 1), np.stack((si, c), 1)), 1)
    u, _, vt = np.linalg.svd(s)
    v = np.swapaxes(vt, 1, 2)
    sign = np.sign(np.linalg.det(v) * np.linalg.det(u))
    v[:, :, -1] *= np.where(sign < 0, -1.0, 1.0)[:, None]
    return v @ np.swapaxes(u, 1, 2)


def _svd_energy(points, reference, rotations) -> float:
    """SVD-ARAP energy ``sum_i sum_j |e'_ij - R_i e_ij|^2`` over incident edges."""
    e = np.diff(reference, axis=0)
    ep = np.diff(points, axis=0)
    left = ep - np.einsum("kab,kb->ka", rotations[:-1], e)
    right = ep - np.einsum("kab,kb->ka", rotations[1:], e)
    return float(np.sum(left * left) + np.sum(right * right))


def _svd_global(reference, rotations, fixed_idx, fixed_pos) -> np.ndarray:
    """Positions minimizing the ARAP energy for given rotations, fixed samples held.

    The energy is ``2 sum_k |e'_k - t_k|^2 + const`` with edge targets
    ``t_k = (R_k + R_{k+1}) e_k / 2``: a path-Laplacian (tridiagonal) system,
    solved here exactly in O(n): between consecutive fixed samples the edges
    are ``t_k`` plus an equal share of the mismatch, outside them ``t_k``.
    It is solved for the displacement from the reference, which keeps an
    unmodified reference exact.
    """
    e = np.diff(reference, axis=0)
    rot = 0.5 * (rotations[:-1] + rotations[1:])
    shift = np.einsum("kab,kb->ka", rot, e) - e  # t_k - e_k
    n, d = reference.shape
    cum = np.zeros((n, d))
    np.cumsum(shift, axis=0, out=cum[1:])
    targets = fixed_pos - reference[fixed_idx]
    # Segment s of sample j: the last fixed sample at or before j (0 before the first).
    seg = np.clip(np.searchsorted(fixed_idx, np.arange(n), side="right") - 1, 0, None)
    left = fixed_idx[seg]
    disp = targets[seg] + cum - cum[left]
    inner = (np.arange(n) > left) & (seg < len(fixed_idx) - 1)
    if np.any(inner):
        right = fixed_idx[np.minimum(seg + 1, len(fixed_idx) - 1)]
        gap = (right - left).astype(float)
        mismatch = targets[np.minimum(seg + 1, len(fixed_idx) - 1)] - targets[seg] - (
            cum[right] - cum[left]
        )
        frac = np.where(inner, (np.arange(n) - left) / np.maximum(gap, 1.0), 0.0)
        disp += frac[:, None] * mismatch
    result = reference + disp
    result[fixed_idx] = fixed_pos
    return result


def _svd_arap(start, reference, fixed_idx, max_iterations, tolerance) -> tuple:
    """Classic SVD-based ARAP (local/global iteration) on a polyline, (n, d) arrays.

    Local step: per-sample rotations fitted to the reference edges at each
    sample (:func:`_fit_rotations`); global step: the banded (here
    tridiagonal, solved in closed form) Laplacian system for the positions
    with the fixed samples held (:func:`_svd_global`). The energy never
    increases; converged when a round lowers it by at most ``tolerance``
    (relative). Long chains converge slowly: on 1000-sample LASA edits the
    energy still falls after 10^4 rounds.
    """
    points = start.copy()
    fixed_pos = start[fixed_idx]
    e = np.diff(reference, axis=0)
    rotations = _fit_rotations(e, np.diff(points, axis=0))
    energy = _svd_energy(points, reference, rotations)
    report = _Report(converged=energy == 0.0)
    while report.iterations < max_iterations and not report.converged:
        report.iterations += 1
        candidate = _svd_global(reference, rotations, fixed_idx, fixed_pos)
        candidate_rotations = _fit_rotations(e, np.diff(candidate, axis=0))
        new_energy = _svd_energy(candidate, reference, candidate_rotations)
        if new_energy > energy:  # only rounding can do this: no progress left
            report.converged = True
            break
        points, rotations = candidate, candidate_rotations
        report.converged = energy - new_energy <= tolerance * energy or new_energy == 0.0
        energy = new_energy
    report.cost = energy
    return points, report


# ----------------------------------------------------------------- entry


def _check_fixed(fixed, n: int) -> np.ndarray:
    index = np.asarray(fixed).ravel()
    if index.size == 0:
        return np.zeros(0, dtype=np.intp)
    if not np.issubdtype(index.dtype, np.integer):
        raise InputError(f"`fixed` must hold integer indices, got dtype {index.dtype}")
    bad = index[(index < 0) | (index >= n)]
    if bad.size:
        raise ConstraintError(
            f"`fixed` index {int(bad[0])} is out of range: expected 0 <= index < {n}"
        )
    return np.unique(index.astype(np.intp))


def _check_options(method, max_iterations, tolerance) -> tuple[int, float]:
    if method not in METHODS:
        raise InputError(f"`method` must be one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)):
        raise InputError(f"`max_iterations` must be a whole number, got {max_iterations!r}")
    if max_iterations < 1:
        raise InputError(f"`max_iterations` must be at least 1, got {max_iterations!r}")
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float, np.number)):
        raise InputError(f"`tolerance` must be a number, got {tolerance!r}")
    tolerance = float(tolerance)
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise InputError(f"`tolerance` must be a finite number >= 0, got {tolerance!r}")
    return int(max_iterations), tolerance


def arap(
    points,
    reference,
    fixed,
    *,
    method: str = "relaxed",
    mu: float = 0.1,
    max_iterations: int = 100,
    tolerance: float = 1e-10,
) -> np.ndarray:
    """Restore the local shape of an edited trajectory (seed paper IV-C).

    Parameters
    ----------
    points : array-like, shape (n, d)
        The start, usually the Laplacian result (eq 14). d >= 2.
    reference : array-like, shape (n, d)
        The aligned reference whose angles (eq 17) and length ratios
        (eq 18) are to be kept.
    fixed : array-like of int, shape (k,)
        Samples held exactly where ``points`` has them (the constraints).
        ``method="svd"`` needs k >= 1.
    method : {"relaxed", "relaxed-fast", "svd"}
        ``"relaxed"``: minimize eq 21 to convergence (Levenberg-Marquardt,
        banded; a local minimum, see the module docstring). ``"relaxed-fast"``:
        the paper's approximation. ``"svd"``: classic SVD-based ARAP.
    mu : float
        Weight of the length-ratio terms in eq 21 (>= 0; the paper finds
        0.01 - 1 works). Unused by ``"svd"``.
    max_iterations : int
        Iteration limit per descent, >= 1 (``"relaxed"``, ``"relaxed-fast"``:
        linear solves, accepted or not; ``"svd"``: local/global rounds).
    tolerance : float
        Convergence: relative decrease of the cost (``"svd"``: of its ARAP
        energy) in one iteration, >= 0. ``"relaxed-fast"`` also stops when
        no sample is left to update.

    Returns
    -------
    ndarray, shape (n, d)
        The result. For the relaxed methods its eq-21 cost is never higher
        than that of ``points``; for ``"svd"`` its ARAP energy is never
        higher than after the first round.

    Raises
    ------
    InputError
        Bad shapes, non-finite values, unknown method, bad options.
    ConstraintError
        A fixed index out of range, or no fixed sample for ``"svd"``.
    SolverError
        If the result is not finite.

    Warns
    -----
    RuntimeWarning
        If ``max_iterations`` is reached before convergence; the best
        iterate so far is returned.
    """
    points, reference = _check_pair(points, reference)
    mu = _check_mu(mu)
    max_iterations, tolerance = _check_options(method, max_iterations, tolerance)
    n = len(points)
    fixed = _check_fixed(fixed, n)
    if method == "svd" and fixed.size == 0:
        raise ConstraintError("arap method 'svd' needs at least one fixed sample, got none")
    if n < 3:
        return points.copy()
    free = np.ones(n, dtype=bool)
    free[fixed] = False
    if method == "svd":
        result, report = _svd_arap(points, reference, fixed, max_iterations, tolerance)
    else:
        solver = _relaxed_exact if method == "relaxed" else _relaxed_fast
        result, report = solver(points, reference, free, math.sqrt(mu), max_iterations, tolerance)
    if not report.converged:
        warnings.warn(
            f"arap ({method}) did not converge in {max_iterations} iterations; "
            "returning the best iterate",
            RuntimeWarning,
            stacklevel=2,
        )
    if not np.all(np.isfinite(result)):
        raise SolverError(f"arap ({method}) produced non-finite values")
    return result


# ---------------------------------------------------------------- the stage


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    start = np.array(state.points, dtype=float)
    start[state.indices] = state.targets
    points = arap(
        start,
        state.reference,
        state.indices,
        method=params["method"],
        mu=params["mu"],
        max_iterations=params["max_iterations"],
        tolerance=params["tolerance"],
    )
    return state.replace(points=points)


STAGE = Stage(
    name="arap",
    run=_run,
    params=(
        Param("method", str, "relaxed",
              "relaxed (exact eq 21), relaxed-fast (the paper's approximation) or svd",
              choices=METHODS, flag="--arap"),
        Param("mu", float, 0.1, "weight of the length-ratio terms of eq 21", minimum=0,
              flag="--mu"),
        Param("max_iterations", int, 100, "iteration limit (warns when reached)", minimum=1,
              flag="--arap-iterations"),
        Param("tolerance", float, 1e-10, "relative cost decrease that counts as converged",
              minimum=0, flag=None),
    ),
    help="Relaxed ARAP (eqs 17-23): restore angles and length ratios of the reference.",
)

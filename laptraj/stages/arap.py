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
    Minimizes eq 21 to convergence by Levenberg-Marquardt, in any d. The
    residuals are ``theta_i`` and ``sqrt(mu) * sign(l) * (exp(|l|) - 1)``
    with ``l = log r_mod - log r_ref``: the same squares as eq 20, but
    smooth (eq 20 itself has a ``|x|``-like kink at zero on which
    Gauss-Newton stalls). Each residual touches three consecutive samples,
    so the Gauss-Newton matrix is block pentadiagonal and every damped step
    is one banded Cholesky solve: O(n d^3) per iteration. When Gauss-Newton
    slows down (a nonzero-residual minimum) the second-order terms are
    added (Newton), which are just as banded. See
    :func:`_levenberg_marquardt`; d >= 3 below.
``"relaxed-fast"``
    The paper's approximation (search space restricted per sample, active
    samples only, a gradient threshold): see :func:`_relaxed_fast`.
``"svd"``
    The classic as-rigid-as-possible local/global iteration (Sorkine and
    Alexa) on the polyline: a rotation per sample fitted by SVD to the
    reference edges around it, then a Laplacian solve for the positions. It
    converges linearly and slowly; it stops when a round moves no sample by
    more than ``SVD_STEP_TOLERANCE`` (2e-4) of the path length
    (:func:`_svd_arap`).

Trajectories whose samples (start and reference together) span fewer than
d dimensions, such as a planar edit in 3-D, are solved by the relaxed
methods in that subspace (:func:`_subspace`).

d >= 3: torsion and the cone of eq 17
-------------------------------------
Eq 21 sees turning angles and length ratios only, not torsion (rotation of
the rest of the curve about a segment), so in d >= 3 a curve can usually
keep every angle and ratio of the reference and still meet the constraints
by twisting: the minimum is 0, reached on a whole family of curves
(measured: scipy's least_squares and this solver both reach 1e-24 - 1e-28
on 3-D random walks, lifted LASA shapes and helices). Levenberg-Marquardt
ends on the member its damped steps lead to from the start (on lifted
LASA edits, within 7% of the extent of the start), and Gauss-Newton's
quadratic convergence on such zero-residual problems ends at the rounding
floor of the cost. J^T J is rank-deficient there (torsion is free), which
the damping handles. What it does not handle is the cone of the unsigned
angle: ``phi = |v|`` for the tangent vector ``v`` of ``c_i`` relative to
``c_{i-1}``, so tilting a joint out of its bending plane by ``q`` raises
the angle by ``q^2 / (2 phi)``, to which any linearization is blind; on
densely sampled curves (milliradians per sample) Gauss-Newton's steps
tilt by far more than ``phi`` and the cost explodes (measured on a
1000-sample GShape edit lifted to 3-D: 0.028 to 19 in the first step), after
which the damping grows until the descent crawls. The solver therefore adds a per-term curvature
``K_i q_i^2`` for the tilt, ``K_i`` the secant of the cone along the last
step (:func:`_cone_curvature`, between the Newton curvature and the
tangent-plane majorizer): steps out of the plane are kept to what the cone
allows while the rest of the step is free (the same first step: 0.028 to
0.0013). Measured (the benchmark's edit, lifted): n = 1000 converges in 13
iterations, n = 10^4 in 23. In 1-D the angles are 0 or pi
and cannot change continuously: only the length ratios act, and the result
keeps every reversal of the start.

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

from laptraj.errors import ConstraintError, ConvergenceWarning, InputError, SolverError
from laptraj.stages.base import EditState, Param, Stage, check_fixed

METHODS = ("relaxed", "relaxed-fast", "svd")

#: Segments at most this fraction of the reference's length are degenerate.
DEGENERATE_FRACTION = 1e-12

#: Below this sine of the turning angle (d >= 3) the bending direction of the
#: modified trajectory is taken as undefined and a fallback is used. The
#: sine is computed from unit vectors to ~1e-16 absolute, so the direction is
#: good to ~1e-4 rad here; the exact solver needs it on curves that are
#: straight to 1e-9 rad (densely sampled LASA shapes lifted to 3-D).
COLLINEAR_SINE = 1e-12

#: relaxed: switch from Gauss-Newton to Newton steps once an accepted step
#: lowers the cost by less than this fraction (d <= 2), or NEWTON_PATIENCE
#: accepted steps in a row do (d >= 3, where the first steps are often
#: small while the cone curvature is large).
NEWTON_SWITCH = 1e-2
NEWTON_PATIENCE = 3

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
#: most STALL_DECREASE (relative) and by more than STALL_RATIO times the step
#: before (a crawl, not a fast linear convergence) counts as converged.
STALL_DECREASE = 1e-6
STALL_ITERATIONS = 5
STALL_RATIO = 0.5

#: relaxed: trajectories whose samples span fewer than d dimensions (singular
#: values of the centered samples at most this fraction of the largest) are
#: solved in their own affine subspace.
FLAT_TOLERANCE = 1e-12

#: relaxed: above this many samples, solve coarse to fine.
MULTILEVEL_SIZE = 3000
COARSENING = 8

#: svd: converged when a round moves no sample by more than this fraction of
#: the reference's path length.
SVD_STEP_TOLERANCE = 2e-4

_DAMPING0 = 1e-9  # initial damping, relative to the Gauss-Newton diagonal (2-D)
_DAMPING0_CONE = 1e-6  # the same, d >= 3
_CONE_INITIAL = 1.0  # the cone curvature K at the start (the majorizer)
_CONE_DECAY = 0.5  # K falls by at most this factor per accepted step
_SHRINK = 0.1  # strongest damping decrease after a very good step (Nielsen)
_DAMPING_FLOOR = 1e-8  # d >= 3: lambda after a rejected or poor step is at least this
_MAX_DAMPING = 1e20


# ---------------------------------------------------------------- geometry


def _as_points(points, name: str, min_dim: int = 1) -> np.ndarray:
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
        A trajectory, d >= 1 (in 1-D every angle is 0 or pi).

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
        A trajectory, d >= 1 (in 1-D every angle is 0 or pi).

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
    ``(-x, x - y, y)``. With second-order terms (Newton) a third row holds
    a PSD pseudo-residual (value 0), and ``haa``, ``hab``, ``hbb``
    (d, d, m) the rest of ``sum_k r_k grad^2 r_k`` acting on ``a``, on
    ``a`` and ``b`` together, and on ``b`` (``hab`` is None in 2-D, where
    the angle separates into a function of ``a`` plus one of ``b``).
    """

    r: np.ndarray
    x: np.ndarray
    y: np.ndarray
    haa: np.ndarray | None = None
    hbb: np.ndarray | None = None
    hab: np.ndarray | None = None


def _linearize(edges: _Edges, terms: _Terms, sqrt_mu: float, second_order: bool = False,
               tilt: bool = True):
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
    # The angle. In the bending plane (basis ua, w) phi = angle(b) - angle(a)
    # separates: grad^2 phi = +S(ua)/|a|^2 on a and -S(ub)/|b|^2 on b with
    # S(v) = rot(v) v^T + v rot(v)^T, rot turning ua into w (rot(ub) = cos w -
    # sin ua), and theta grad^2 theta = -theta grad^2 phi. Out of the plane
    # (projector Q, d >= 3) grad^2 phi is cot(phi)/|a|^2 Q on a, cot(phi)/|b|^2 Q
    # on b and -Q/(|a||b| sin phi) between them: the cone of eq 17, unbounded
    # as phi -> 0 or pi (see _cone_curvature).
    # (Signed 2-D mode: w = rot(ua) and ``sine`` is signed; the same formulas.)
    coef = np.where(angle_ok, theta, 0.0)
    rot_b = cos * w - sine * ua
    haa -= coef * _sym(ua, w) / (la * la)
    hbb += coef * _sym(ub, rot_b) / (lb * lb)
    hab = None
    if d > 2:
        # In tilts (x, y) = (da.n/|a|, db.n/|b|) out of the plane this is
        # -theta/sin [[cos, -1], [-1, cos]]: theta tan(phi/2) on x = y and
        # -theta cot(phi/2) on x = -y. Without ``tilt`` the mode of the nearer
        # cone tip (unbounded: the second for phi < pi/2, the first above) is
        # left out, for _cone_curvature.
        out_of_plane = _complement(ua, w)
        if tilt:
            sin_safe = np.maximum(sin, np.finfo(float).tiny)
            aa, ab = -coef * cos / sin_safe, coef / sin_safe
        else:  # keep the mode of the far tip, whose curvature is bounded by |theta|
            near = cos >= 0.0
            half = 0.5 * coef * sin / (1.0 + np.abs(cos))
            aa = np.where(near, half, -half)
            ab = half
        haa += (aa / (la * la)) * out_of_plane
        hbb += (aa / (lb * lb)) * out_of_plane
        hab = (ab / (la * lb)) * out_of_plane
    return _Linearization(r, x, y, haa, hbb, hab)


def _sym(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v u^T + u v^T`` for columns (d, m), shape (d, d, m)."""
    outer = u[:, None] * v[None]
    return outer + np.swapaxes(outer, 0, 1)


def _complement(ua: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Projectors ``I - ua ua^T - w w^T`` (d, d, m) onto the complement of the bending plane."""
    return np.eye(len(ua))[:, :, None] - ua[:, None] * ua[None] - w[:, None] * w[None]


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
        The modified trajectory, d >= 1.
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
        The modified trajectory, d >= 1.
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
        The modified trajectory, d >= 1.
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
        Shapes that differ or are not (n, d), non-finite values or a bad ``mu``.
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

    The curvature ``haa`` on ``a = p_1 - p_0``, ``hbb`` on ``b = p_2 - p_1``
    and ``hab`` between them becomes the upper (d, d, m) blocks ``M_jl`` of
    the term's three samples.
    """
    x, y = lin.x, lin.y
    g = np.stack((-x, x - y, y), axis=1)
    if lin.haa is None:
        return g, None
    return g, _edge_to_sample_blocks(lin.haa, lin.hbb, lin.hab)


def _edge_to_sample_blocks(haa, hbb, hab=None) -> dict:
    """Blocks ``M_jl`` (j <= l) of the quadratic form on ``(a, b)`` in the samples."""
    blocks = {(0, 0): haa, (0, 1): -haa, (1, 1): haa + hbb, (1, 2): -hbb, (2, 2): hbb}
    if hab is not None:
        hba = np.swapaxes(hab, 0, 1)
        blocks[(0, 1)] = blocks[(0, 1)] + hab
        blocks[(1, 1)] = blocks[(1, 1)] - hab - hba
        blocks[(1, 2)] = blocks[(1, 2)] + hab
        blocks[(0, 2)] = -hab
    return blocks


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


# -------------------------------------------------------- the exact solver


@dataclasses.dataclass(frozen=True)
class _Cone:
    """What the cone curvature of the angle terms (d >= 3) needs, per term.

    For a step ``(da, db)`` on ``a = c_{i-1}``, ``b = c_i``,
    ``q = sqrt(weight) |plane (db / |b| - cos da / |a|)|`` is the angle by
    which it tilts ``b`` against ``a`` out of their bending plane, seen from
    the nearer tip of the cone (``phi = 0`` or ``pi``): the first-order
    change of the tangent vector ``log_u(ub)`` perpendicular to itself,
    ``u = ua`` or ``-ua``, whose length is the distance ``t`` to that tip;
    ``weight = (t / sin phi)^2``.
    """

    weight: np.ndarray  # (m,), 0 for terms left out
    plane: np.ndarray  # (d, d, m) projectors onto the complement of the bending plane
    cos: np.ndarray  # (m,)
    phi: np.ndarray  # (m,) modified turning angles
    la: np.ndarray  # (m,)
    lb: np.ndarray  # (m,)


def _cone(edges: _Edges, terms: _Terms) -> _Cone:
    ua, ub = edges.units[:, :-1], edges.units[:, 1:]
    cos, sin, phi, side = _turning(ua, ub)
    w = _bend_directions(ua, sin, side, terms)
    ok = terms.active & ~edges.degenerate[:-1] & ~edges.degenerate[1:]
    tip = np.minimum(phi, np.pi - phi)
    ratio = np.where(sin > COLLINEAR_SINE, tip / np.maximum(sin, np.finfo(float).tiny), 1.0)
    return _Cone(np.where(ok, ratio * ratio, 0.0), _complement(ua, w), cos, phi,
                 edges.lengths[:-1], edges.lengths[1:])


def _cone_blocks(cone: _Cone, curvature: np.ndarray) -> dict:
    """Sample blocks of ``sum_i curvature_i q_i^2`` (see :class:`_Cone`)."""
    k = curvature * cone.weight
    scale_a = cone.cos / cone.la
    inv_b = 1.0 / cone.lb
    return _edge_to_sample_blocks(
        (k * scale_a * scale_a) * cone.plane, (k * inv_b * inv_b) * cone.plane,
        (-k * scale_a * inv_b) * cone.plane,
    )


def _cone_curvature(cone: _Cone, terms: _Terms, g: np.ndarray, move: np.ndarray) -> np.ndarray:
    """Per-term curvature ``K`` in ``q`` that the cone of eq 17 shows along a step.

    Near its tip the angle is ``t = sqrt(p^2 + q^2)`` (``t`` = phi, or pi -
    phi near pi), with ``p`` the in-plane part after the step (linearized)
    and ``q`` the tilt out of the plane (:class:`_Cone`), so the angle term
    is ``(t_ref - sqrt(p^2 + q^2))^2``: a cone-tipped surface that no
    linearization sees. Gauss-Newton counts the tilt as free, while it
    changes the angle by about ``q^2 / (2 t)``, unbounded relative to the
    term as ``t -> 0`` (densely sampled curves turn by milliradians per
    sample). The quadratic ``p``-model plus ``K q^2`` is exact along the
    step for ``K = 1 - 2 t_ref / (p + sqrt(p^2 + q^2))``; it lies between the
    Newton curvature ``1 - t_ref / p`` (small ``q``) and 1 (large ``q``:
    the tangent-plane majorizer ``|v - t_ref v / |v||^2`` of the term as a
    function of the tangent vector ``v``). Returned clipped to [0, 1].
    ``g`` (R, 3, d, m) are the sample gradients, ``move`` (d, n) the step.
    """
    m = len(cone.phi)
    change = g[0, 0] * move[:, :m]
    change += g[0, 1] * move[:, 1 : m + 1]
    change += g[0, 2] * move[:, 2:]
    after = cone.phi - np.sum(change, axis=0)  # theta = phi_ref - phi
    near = cone.phi <= 0.5 * np.pi
    p = np.abs(np.where(near, after, np.pi - after))
    t_ref = np.where(near, terms.phi, np.pi - terms.phi)
    tilt = (move[:, 2:] - move[:, 1:-1]) / cone.lb
    tilt -= (cone.cos / cone.la) * (move[:, 1:-1] - move[:, :-2])
    tilt = np.einsum("ijm,jm->im", cone.plane, tilt)
    q2 = cone.weight * _dot(tilt, tilt)
    curvature = 1.0 - 2.0 * t_ref / np.maximum(p + np.sqrt(p * p + q2), np.finfo(float).tiny)
    return np.clip(curvature, 0.0, 1.0)


def _rounding(edges: _Edges, terms: _Terms, sqrt_mu: float, magnitude: float):
    """Rounding errors (variances) of the two residuals of every term, each (m,).

    A coordinate of size ``magnitude`` is known to ``eps * magnitude``; the
    angle of a term then moves by about that over its segment lengths, the
    ratio residual by that times ``sqrt(mu) e^|l|``. A cost below the sum of
    these cannot be told from zero (see :func:`_levenberg_marquardt`).
    """
    la, lb = edges.lengths[:-1], edges.lengths[1:]
    error = np.finfo(float).eps * magnitude * (1.0 / la + 1.0 / lb)
    error = np.where(terms.active, error * error, 0.0)
    dl = np.minimum(np.abs(np.log(lb / la) - terms.dlog), 300.0)
    return error, error * (sqrt_mu * sqrt_mu) * np.exp(2.0 * dl)


def _cost_parts(columns: np.ndarray, terms: _Terms, sqrt_mu: float):
    """Cost, the part of it that no continuous motion changes (d == 1), and the edges."""
    edges = _edges(columns, terms.tol)
    theta, s, _ = _residuals(
        edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:], edges.lengths[1:],
        terms, sqrt_mu,
    )
    angles = float(np.dot(theta, theta))
    fixed_part = angles if len(columns) == 1 else 0.0
    return angles + float(np.dot(s, s)), fixed_part, edges


def _levenberg_marquardt(start, terms, system, sqrt_mu, max_iterations, tolerance):
    """Damped (Gauss-)Newton on eq 21, component-major points (d, n), any d.

    Every iteration is one banded Cholesky solve of ``(A + lambda D) step =
    -J^T r`` with Moré's scaling ``D`` (:class:`_Damping`) and Nielsen's
    update of ``lambda`` from the ratio of actual to predicted decrease. A
    step is taken only if the true cost decreases, so the result is never
    worse than the start. ``A`` is Gauss-Newton while the cost falls fast;
    once an accepted step lowers it by less than ``NEWTON_SWITCH``
    (relative) the second-order terms are added (Newton), which turns the
    linear convergence of Gauss-Newton on a nonzero-residual problem into a
    quadratic one. In d >= 3, ``A`` also holds the cone curvature of the
    angle terms, ``sum K_i q_i^2`` (:func:`_cone_curvature`): ``K_i`` starts
    at 1 (a majorizer), is set after every trial to the curvature the cone
    showed along that step, and at most halves per accepted step, so it
    fades as the steps shrink, and Gauss-Newton keeps its quadratic
    convergence on the zero-residual problems of d >= 3 (module docstring).

    Converged: the cost is at its rounding floor (:func:`_rounding`; the
    usual end in d >= 3, where the minimum is mostly 0); a rejected step's
    predicted decrease is below the rounding error of the cost; an
    accepted step lowers the cost by at most ``tolerance`` (relative); or
    ``STALL_ITERATIONS`` accepted steps in a row each lower it by at most
    ``STALL_DECREASE`` without shrinking fast (the rounding-limited crawl of
    very long stretches, condition ~ stretch length^4); or no step can
    lower the cost. In 1-D the angles
    (0 or pi) cannot change continuously: the tests see the length-ratio
    part of the cost only.
    """
    d, n = start.shape
    points = start.copy()
    cost, fixed_part, edges = _cost_parts(points, terms, sqrt_mu)
    report = _Report(cost=cost)
    magnitude = float(np.max(np.abs(start)))
    floor = float(np.sum(np.add(*_rounding(edges, terms, sqrt_mu, magnitude))))
    if cost - fixed_part <= floor:
        report.converged = True
        return points, report
    cone_on = d > 2
    damping = (_Damping(system.size, system.k) if d < 3
               else _Damping(system.size, system.k, _DAMPING0_CONE, _DAMPING_FLOOR))
    curvature = np.full(n - 2, _CONE_INITIAL)  # the cone curvature K (d >= 3)
    patience = 1 if d < 3 else NEWTON_PATIENCE
    second_order = False
    fresh = stale = True
    slow = slow_gauss_newton = 0
    last_decrease = math.inf
    while report.iterations < max_iterations:
        if fresh:
            lin = _linearize(edges, terms, sqrt_mu, second_order, tilt=not cone_on)
            g, blocks = _sample_gradients(lin)
            cone = _cone(edges, terms) if cone_on else None
            fresh, stale = False, True
        if stale:
            if cone_on:
                extra = _cone_blocks(cone, curvature)
                if blocks is not None:
                    extra = {key: blocks[key] + value if key in blocks else value
                             for key, value in extra.items()}
                band, grad, diag = system.assemble(g, lin.r, extra)
            else:
                band, grad, diag = system.assemble(g, lin.r, blocks)
            damping.rescale(diag)
            stale = False
        report.iterations += 1
        step, predicted = _damped_step(band, grad, damping, system.u)
        if step is None:
            if cone_on and second_order:  # indefinite: back to Gauss-Newton for now
                second_order, fresh, slow_gauss_newton = False, True, 0
            else:
                damping.rejected()
            continue
        move = step.reshape(n, d).T
        trial = points + move
        trial_cost, trial_fixed, trial_edges = _cost_parts(trial, terms, sqrt_mu)
        if cone_on:
            shown = _cone_curvature(cone, terms, g, move)
        if trial_cost < cost:
            decrease = cost - trial_cost
            damping.accepted(decrease / predicted if predicted > 0 else 0.0)
            points, cost, fixed_part, edges = trial, trial_cost, trial_fixed, trial_edges
            fresh = True
            curvature = np.maximum(shown, _CONE_DECAY * curvature) if cone_on else curvature
            variable = cost - fixed_part
            if variable <= 100.0 * floor:  # near the floor: refresh it
                floor = float(np.sum(np.add(*_rounding(edges, terms, sqrt_mu, magnitude))))
            relative = decrease / (variable + decrease)
            crawl = relative <= STALL_DECREASE and decrease > STALL_RATIO * last_decrease
            slow = slow + 1 if crawl else 0
            last_decrease = decrease
            if variable <= floor or relative <= tolerance or slow >= STALL_ITERATIONS:
                report.converged = True
                break
            slow_gauss_newton = slow_gauss_newton + 1 if relative < NEWTON_SWITCH else 0
            if slow_gauss_newton >= patience and not second_order:
                second_order = True
        else:
            # The cost's rounding error: 2 sqrt(sum r^2 var(r)) + sum var(r).
            angle_var, ratio_var = _rounding(edges, terms, sqrt_mu, magnitude)
            floor = float(np.sum(angle_var + ratio_var))
            r2 = lin.r * lin.r
            noise = 2.0 * math.sqrt(float(r2[0] @ angle_var + r2[1] @ ratio_var))
            noise += floor + 4.0 * np.finfo(float).eps * cost
            if predicted <= noise or damping.value > _MAX_DAMPING:
                report.converged = True  # nothing representable left to gain
                break
            if cone_on and np.any(shown > curvature):
                curvature = np.maximum(shown, curvature)
                stale = True
            damping.rejected()
    report.cost = cost
    return points, report


def _relaxed_exact(start, reference, free, sqrt_mu, max_iterations, tolerance):
    """The exact relaxed ARAP solver; ``start`` and the result are (n, d).

    Long trajectories (more than ``MULTILEVEL_SIZE`` samples) are solved
    coarse to fine (:func:`_relaxed_multilevel`), others by
    :func:`_relaxed_two_paths`.
    """
    if len(start) > MULTILEVEL_SIZE and free.any():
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
    """One descent on eq 21 from ``start`` (n, d), in the full space."""
    n, d = start.shape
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
    "Local minima" in the module docstring). Other d: one descent (in
    d >= 3 a turn can change continuously through the third dimension, so
    there are no mirror branches to choose between).

    Every descent only takes cost-lowering steps, so the result is never
    worse than the start.
    """
    n, d = start.shape
    terms = _reference_terms(reference)
    columns = _columns(start)
    if not free.any():
        cost = _cost_and_edges(columns, terms, sqrt_mu)[0]
        return start.copy(), _Report(converged=True, cost=cost)
    system = _NormalEquations(n, d, free)
    best, report = _levenberg_marquardt(columns, terms, system, sqrt_mu, max_iterations, tolerance)
    if d == 2 and report.cost > 0.0:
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

    With ``paper_rules=False`` only restriction 1 applies.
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
    increases. The iteration converges linearly and slowly: on 1000-sample
    LASA edits the energy still falls after 3000 rounds, by less than 1e-4
    (relative) per round, so a test on the energy alone would never end.
    Converged: a round moves no sample by more than ``SVD_STEP_TOLERANCE``
    of the reference's path length, or lowers the energy by at most
    ``tolerance`` (relative). On the 210 LASA demos with a compressing
    edit the first happens after 17 rounds (median), 75 at most.
    """
    points = start.copy()
    fixed_pos = start[fixed_idx]
    e = np.diff(reference, axis=0)
    length = float(np.sum(np.sqrt(np.sum(e * e, axis=1))))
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
        shift = candidate - points
        moved = math.sqrt(float(np.max(np.sum(shift * shift, axis=1))))
        points, rotations = candidate, candidate_rotations
        report.converged = (
            energy - new_energy <= tolerance * energy
            or new_energy == 0.0
            or moved <= SVD_STEP_TOLERANCE * length
        )
        energy = new_energy
    report.cost = energy
    return points, report


# ----------------------------------------------------------------- entry


def _subspace(points: np.ndarray, reference: np.ndarray):
    """The affine subspace holding both trajectories, if smaller than the space.

    Returns None, or ``(origin (d,), basis (d, r))`` with orthonormal
    columns and ``r < d``: singular values of the centered samples at most
    ``FLAT_TOLERANCE`` times the largest count as zero. Eq 21 only sees
    the trajectories' own geometry, so a planar (or straight) edit in R^d
    is solved in that plane (line), with the 2-D (1-D) solver; in the full
    space its planar optimum would be a saddle from which rounding can
    tip the descent out of the plane.
    """
    d = points.shape[1]
    if d == 1:
        return None
    both = np.vstack((points, reference))
    origin = both.mean(axis=0)
    _, singular, vt = np.linalg.svd(both - origin, full_matrices=False)
    rank = int(np.sum(singular > FLAT_TOLERANCE * singular[0])) if singular[0] > 0 else 0
    if rank >= d:
        return None
    return origin, np.ascontiguousarray(vt[: max(rank, 1)].T)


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
        The start, usually the Laplacian result (eq 14). Any d >= 1; in 1-D
        the angles (0 or pi) cannot change continuously and only the
        length-ratio terms act.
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
        energy) in one iteration, >= 0. Each method has its other tests as
        well: ``"relaxed"`` stops at the rounding floor of the cost (the
        usual end in d >= 3, where the minimum is mostly 0) and when
        progress stalls (:func:`_levenberg_marquardt`); ``"relaxed-fast"``
        when no sample is left to update; ``"svd"`` when a round moves no
        sample by more than ``SVD_STEP_TOLERANCE`` of the path length.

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
    ConvergenceWarning
        (a ``RuntimeWarning``) If ``max_iterations`` is reached before
        convergence; the best iterate so far is returned.
    """
    points, reference = _check_pair(points, reference)
    mu = _check_mu(mu)
    max_iterations, tolerance = _check_options(method, max_iterations, tolerance)
    n = len(points)
    fixed = check_fixed(fixed, n)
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
        flat = _subspace(points, reference)
        if flat is None:
            result, report = solver(points, reference, free, math.sqrt(mu), max_iterations,
                                    tolerance)
        else:
            origin, basis = flat
            reduced, report = solver((points - origin) @ basis, (reference - origin) @ basis,
                                     free, math.sqrt(mu), max_iterations, tolerance)
            result = origin + reduced @ basis.T
            result[fixed] = points[fixed]
            if arap_cost(result, reference, mu) > arap_cost(points, reference, mu):
                result = points.copy()  # rounding of the change of basis, nothing gained
    if not report.converged:
        warnings.warn(
            f"arap ({method}) did not converge in {max_iterations} iterations; "
            "returning the best iterate",
            ConvergenceWarning,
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

"""Derivatives of the eq-21 residuals: the linearization the solvers step on.

Each term of eq 21 depends on ``a = c_{i-1}`` and ``b = c_i``, that is on
the three samples ``p_{i-1}, p_i, p_{i+1}``. :func:`_linearize` returns the
residuals of every term (eqs 19-20 in their smooth form), their gradients,
and optionally the second-order terms ``sum_k r_k grad^2 r_k`` (Newton),
including the out-of-plane curvature of the cone of eq 17 in d >= 3.
:func:`_sample_gradients` turns them into per-sample blocks for the banded
normal equations (:mod:`laptraj.solvers.arap.normal`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from laptraj.solvers.arap.geometry import (
    COLLINEAR_SINE,
    _complement,
    _Edges,
    _perpendicular,
    _reflector,
    _sym,
)
from laptraj.solvers.arap.objective import _residuals, _Terms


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
               tilt: bool = True, residuals: tuple | None = None, bend=None):
    """The linearization at ``edges``; ``residuals``: what :func:`_residuals` returned
    for these edges, when already computed (the cost of an accepted trial); ``bend``:
    their :func:`_bend_directions`, when already computed."""
    ua, ub = edges.units[:, :-1], edges.units[:, 1:]
    la, lb = edges.lengths[:-1], edges.lengths[1:]
    if residuals is None:
        residuals = _residuals(ua, la, ub, lb, terms, sqrt_mu)
    theta, s, (cos, sin, side, dl, mag) = residuals
    w = _bend_directions(ua, sin, side, terms) if bend is None else bend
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
    haa, hbb, hab = _newton_terms(x, y, (ua, ub, la, lb, w, cos, sin, sine), theta, dl, grow,
                                  angle_ok, terms, sqrt_mu, tilt)
    return _Linearization(r, x, y, haa, hbb, hab)


def _newton_terms(x, y, geometry, theta, dl, grow, angle_ok, terms: _Terms, sqrt_mu: float,
                  tilt: bool):
    """The second-order terms ``sum_k r_k grad^2 r_k``: ``(haa, hbb, hab)``.

    Fills the pseudo-residual rows ``x[2]``, ``y[2]``; ``geometry`` is
    ``(ua, ub, la, lb, w, cos, sin, sine)`` as in :func:`_linearize`.
    """
    ua, ub, la, lb, w, cos, sin, sine = geometry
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
    if len(ua) > 2:
        on_a, on_b, hab = _out_of_plane(ua, la, lb, w, cos, sin, coef, tilt)
        haa += on_a
        hbb += on_b
    return haa, hbb, hab


def _out_of_plane(ua, la, lb, w, cos, sin, coef, tilt: bool):
    """The angle's curvature out of the bending plane (d >= 3): on a, on b, between."""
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
    return ((aa / (la * la)) * out_of_plane, (aa / (lb * lb)) * out_of_plane,
            (ab / (la * lb)) * out_of_plane)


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

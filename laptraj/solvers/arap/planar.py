"""2-D relaxed ARAP: the banded (Gauss-)Newton system straight from the residuals.

The same matrix, gradient and Gauss-Newton diagonal as
:func:`~laptraj.solvers.arap.linearization._linearize` followed by
:meth:`~laptraj.solvers.arap.normal._NormalEquations.assemble_edges`, with
the 2-D structure used: every block is 2 x 2 and symmetric where it sits on
an edge's diagonal, so it is three rows of numbers rather than a
(2, 2, m) array, and the outer sums of the gradients have closed forms.

Per term, with ``ua``, ``ub`` the unit edges and ``w`` the unit normal of
``ua`` toward which ``ub`` turns, ``ub = cos ua + sine w`` and the angle
gradients are ``w / |a|`` on ``a`` and ``v / |b|`` on ``b`` with
``v = sine ua - cos w`` (a unit vector normal to ``ub``); the ratio
gradients are ``-k ua / |a|`` and ``k ub / |b|`` (``k = sqrt(mu) e^|l|``),
with Newton's pseudo-residual row the same times ``sqrt(q)``,
``q = (e^|l| - 1) / e^|l|``. So ``X X^T = I / |a|^2 + (K - 1) ua ua^T / |a|^2``
(``w w^T = I - ua ua^T``), ``K = k^2 (1 + q)`` in Newton mode (``k^2``
otherwise), ``Y Y^T`` likewise with ``ub``, and
``X Y^T = (w v^T - K ua ub^T) / (|a| |b|)``. Terms whose angle is left out
(a degenerate segment) have no angle part; degenerate edges have zero
units, so their ``ua ua^T`` vanishes with the angle part. The Newton blocks
are those of :func:`~laptraj.solvers.arap.linearization._linearize`, 2-D:
``haa = (-kappa R(ua) - theta S(ua, w)) / |a|^2`` and
``hbb = (kappa R(ub) - theta S(ub, v)) / |b|^2``
(``R(u) = I - 2 u u^T``, ``S(u, v) = u v^T + v u^T``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from laptraj.solvers.arap.geometry import _Edges
from laptraj.solvers.arap.objective import _residuals, _Terms


def _planar_system(edges: _Edges, terms: _Terms, sqrt_mu: float, second_order: bool,
                   system, residuals: tuple | None = None, pieces: _Pieces | None = None,
                   grad: np.ndarray | None = None):
    """Residuals (2, m), and the band, gradient and Gauss-Newton diagonal (2-D).

    ``system`` is the :class:`~laptraj.solvers.arap.normal._NormalEquations`
    of an open path (k = 2) whose band is filled; ``residuals`` as for
    ``_linearize``; ``pieces`` and ``grad``: :func:`_planar_pieces` and
    :func:`_planar_gradient` at these edges, when already computed.
    """
    if pieces is None:
        pieces = _planar_pieces(edges, terms, sqrt_mu, residuals)
    frame, theta, s, dl, grow, angle_ok, inv_a, inv_b, inv_la, inv_lb, k = pieces
    big_k = k * k
    if second_order:
        big_k *= 2.0 - 1.0 / grow  # 1 + q
    n = system.n
    m = n - 2
    hd, ho, diag = _edge_blocks(n, frame, inv_a, inv_b, inv_la, inv_lb, big_k)
    if second_order:
        _add_newton(hd, m, frame, theta, dl, grow, angle_ok, terms, sqrt_mu, inv_la, inv_lb)
    band = system.band
    _fill_band(band, hd, ho, n)
    if grad is None:
        grad = _sample_gradient(n, frame, theta, s, inv_a, inv_b, k, inv_la, inv_lb)
    diag = diag.ravel()
    system._hold_fixed(band, grad, diag)
    return np.stack((theta, s)), band, grad, diag


class _Pieces(NamedTuple):
    """What the 2-D system and gradient are made of, per term (:func:`_planar_pieces`)."""

    frame: tuple  # a0, a1, b0, b1, w0, w1, v0, v1: the unit edges and their normals
    theta: np.ndarray
    s: np.ndarray
    dl: np.ndarray
    grow: np.ndarray  # e^|l|
    angle_ok: np.ndarray | None  # None: every term and angle kept
    inv_a: np.ndarray  # 1 / |a| where the angle is kept, else 0
    inv_b: np.ndarray
    inv_la: np.ndarray
    inv_lb: np.ndarray
    k: np.ndarray  # sqrt(mu) e^|l| where the term is kept, else 0


def _planar_pieces(edges: _Edges, terms: _Terms, sqrt_mu: float,
                   residuals: tuple | None = None) -> _Pieces:
    """The residuals, the frame ``ua, ub, w, v`` and the scales of every term (2-D)."""
    ua, ub = edges.units[:, :-1], edges.units[:, 1:]
    la, lb = edges.lengths[:-1], edges.lengths[1:]
    if residuals is None:
        residuals = _residuals(ua, la, ub, lb, terms, sqrt_mu)
    theta, s, (cos, sin, side, dl, mag) = residuals
    a0, a1, b0, b1 = ua[0], ua[1], ub[0], ub[1]
    if terms.signed:
        sine, w0, w1 = side, -a1, a0
    else:
        sign = np.where(side > 0, 1.0, np.where(side < 0, -1.0, terms.side))
        sine, w0, w1 = sin, -sign * a1, sign * a0
    v0 = sine * a0 - cos * w0
    v1 = sine * a1 - cos * w1
    inv_la, inv_lb = 1.0 / la, 1.0 / lb
    grow = np.exp(mag)
    if terms.every and not edges.any_degenerate:  # every term and angle kept
        angle_ok, inv_a, inv_b, k = None, inv_la, inv_lb, sqrt_mu * grow
    else:
        angle_ok = terms.active & ~edges.degenerate[:-1] & ~edges.degenerate[1:]
        inv_a = np.where(angle_ok, inv_la, 0.0)
        inv_b = np.where(angle_ok, inv_lb, 0.0)
        k = np.where(terms.active, sqrt_mu * grow, 0.0)
    return _Pieces((a0, a1, b0, b1, w0, w1, v0, v1), theta, s, dl, grow, angle_ok, inv_a,
                   inv_b, inv_la, inv_lb, k)


def _planar_gradient(pieces: _Pieces, system) -> np.ndarray:
    """``J^T r`` on the samples, ``(2 n,)``, 0 at the fixed samples of ``system``."""
    p = pieces
    grad = _sample_gradient(system.n, p.frame, p.theta, p.s, p.inv_a, p.inv_b, p.k, p.inv_la,
                            p.inv_lb)
    grad[system.fixed_unknowns] = 0.0
    return grad


def _edge_blocks(n: int, frame, inv_a, inv_b, inv_la, inv_lb, big_k):
    """The Gauss-Newton blocks on the edges (``hd``: H_{e,e}, ``ho``: H_{e,e+1}) and
    the samples' diagonal ``(n, 2)``."""
    a0, a1, b0, b1, w0, w1, v0, v1 = frame
    # The gradients' outer sums on the edges (rows 0 and 1, and Newton's pseudo-row).
    alpha_a, alpha_b = inv_a * inv_a, inv_b * inv_b
    gamma_a = big_k * (inv_la * inv_la) - alpha_a
    gamma_b = big_k * (inv_lb * inv_lb) - alpha_b
    ga0, gb0 = gamma_a * a0, gamma_b * b0
    p00, p01, p11 = alpha_a + ga0 * a0, ga0 * a1, alpha_a + gamma_a * a1 * a1
    q00, q01, q11 = alpha_b + gb0 * b0, gb0 * b1, alpha_b + gamma_b * b1 * b1
    beta = inv_a * inv_b
    delta = big_k * (inv_la * inv_lb)
    bw0, bw1, da0, da1 = beta * w0, beta * w1, delta * a0, delta * a1
    xy00, xy01 = bw0 * v0 - da0 * b0, bw0 * v1 - da0 * b1
    xy10, xy11 = bw1 * v0 - da1 * b0, bw1 * v1 - da1 * b1
    m = n - 2
    # Edge e at index e + 1 of the padded rows: H_{e,e} (3 entries), H_{e,e+1} (4).
    hd = np.zeros((3, n + 1))
    ho = np.zeros((4, n))
    hd[0, 1:m + 1], hd[1, 1:m + 1], hd[2, 1:m + 1] = p00, p01, p11
    hd[0, 2:m + 2] += q00
    hd[1, 2:m + 2] += q01
    hd[2, 2:m + 2] += q11
    ho[0, 1:m + 1], ho[1, 1:m + 1], ho[2, 1:m + 1], ho[3, 1:m + 1] = xy00, xy01, xy10, xy11
    diag = np.empty((n, 2))
    np.add(hd[0, :-1], hd[0, 1:], out=diag[:, 0])
    diag[:, 0] -= 2.0 * ho[0]
    np.add(hd[2, :-1], hd[2, 1:], out=diag[:, 1])
    diag[:, 1] -= 2.0 * ho[3]
    return hd, ho, diag


def _add_newton(hd, m: int, frame, theta, dl, grow, angle_ok, terms: _Terms, sqrt_mu: float,
                inv_la, inv_lb) -> None:
    """Newton's second-order terms added to the edge blocks ``hd`` (in place)."""
    a0, a1, b0, b1, w0, w1, v0, v1 = frame
    expm1 = grow - 1.0
    kappa = (sqrt_mu * sqrt_mu) * np.sign(dl) * expm1 * grow
    if angle_ok is None:  # every term and angle kept
        coef = theta
    else:
        kappa = np.where(terms.active, kappa, 0.0)
        coef = np.where(angle_ok, theta, 0.0)
    # haa = (-kappa R(ua) - coef S(ua, w)) / la^2; hbb = (kappa R(ub) - coef S(ub, v)) / lb^2
    ka, ca = -kappa * (inv_la * inv_la), coef * (inv_la * inv_la)
    kb, cb = kappa * (inv_lb * inv_lb), coef * (inv_lb * inv_lb)
    hd[0, 1:m + 1] += ka * (1.0 - 2.0 * a0 * a0) - 2.0 * ca * a0 * w0
    hd[1, 1:m + 1] += -2.0 * ka * a0 * a1 - ca * (a0 * w1 + a1 * w0)
    hd[2, 1:m + 1] += ka * (1.0 - 2.0 * a1 * a1) - 2.0 * ca * a1 * w1
    hd[0, 2:m + 2] += kb * (1.0 - 2.0 * b0 * b0) - 2.0 * cb * b0 * v0
    hd[1, 2:m + 2] += -2.0 * kb * b0 * b1 - cb * (b0 * v1 + b1 * v0)
    hd[2, 2:m + 2] += kb * (1.0 - 2.0 * b1 * b1) - 2.0 * cb * b1 * v1


def _fill_band(band, hd, ho, n: int) -> None:
    """The samples' band of the normal equations from the edge blocks ``hd``, ``ho``."""
    # Samples: A_{s,s} = H_{s-1,s-1} + H_{s,s} - H_{s-1,s} - H_{s,s-1},
    # A_{s,s+1} = H_{s-1,s} - H_{s,s} + H_{s,s+1}, A_{s,s+2} = -H_{s,s+1};
    # unknown (s, c) of band row 5 - dist is band[5 - dist, 2 s + c], kept here as
    # entries[c, 5 - dist, s]: rows written contiguously, then one transposing copy
    # into the band (whose entries of one sample are 96 bytes apart).
    m = n - 2
    entries = np.empty((2, 6, n))
    entries[:, :, :2] = 0.0  # the couplings to samples before the first
    entries[0, 0] = 0.0  # A_{s-3,s}[1, 0]: samples three apart are not coupled
    np.add(hd[0, :-1], hd[0, 1:], out=entries[0, 5])
    entries[0, 5] -= 2.0 * ho[0]
    np.add(hd[2, :-1], hd[2, 1:], out=entries[1, 5])
    entries[1, 5] -= 2.0 * ho[3]
    np.add(hd[1, :-1], hd[1, 1:], out=entries[1, 4])
    entries[1, 4] -= ho[1]
    entries[1, 4] -= ho[2]
    # A_{s,s+1} for s = 0 .. n - 2, at column 2 (s + 1) + c2.
    np.subtract(ho[0, :-1], hd[0, 1:-1], out=entries[0, 3, 1:])
    entries[0, 3, 1:] += ho[0, 1:]
    np.subtract(ho[3, :-1], hd[2, 1:-1], out=entries[1, 3, 1:])
    entries[1, 3, 1:] += ho[3, 1:]
    np.subtract(ho[1, :-1], hd[1, 1:-1], out=entries[1, 2, 1:])  # (0, 1)
    entries[1, 2, 1:] += ho[1, 1:]
    np.subtract(ho[2, :-1], hd[1, 1:-1], out=entries[0, 4, 1:])  # (1, 0)
    entries[0, 4, 1:] += ho[2, 1:]
    # A_{s,s+2} for s = 0 .. n - 3, at column 2 (s + 2) + c2.
    np.negative(ho[0, 1:m + 1], out=entries[0, 1, 2:])
    np.negative(ho[3, 1:m + 1], out=entries[1, 1, 2:])
    np.negative(ho[1, 1:m + 1], out=entries[1, 0, 2:])
    np.negative(ho[2, 1:m + 1], out=entries[0, 2, 2:])
    band.T.reshape(n, 2, 6)[...] = entries.transpose(2, 0, 1)


def _sample_gradient(n: int, frame, theta, s, inv_a, inv_b, k, inv_la, inv_lb):
    """``J^T r`` on the samples, ``(2 n,)``."""
    a0, a1, b0, b1, w0, w1, v0, v1 = frame
    m = n - 2
    # J^T r on the edges, then on the samples: g_s = G_{s-1} - G_s.
    ra, rb = theta * inv_a, s * k
    rk_a, rk_b = rb * inv_la, rb * inv_lb
    edge_grad = np.zeros((n + 1, 2))
    edge_grad[1:m + 1, 0] = ra * w0 - rk_a * a0
    edge_grad[1:m + 1, 1] = ra * w1 - rk_a * a1
    rb_angle = theta * inv_b
    edge_grad[2:m + 2, 0] += rb_angle * v0 + rk_b * b0
    edge_grad[2:m + 2, 1] += rb_angle * v1 + rk_b * b1
    return (edge_grad[:-1] - edge_grad[1:]).ravel()

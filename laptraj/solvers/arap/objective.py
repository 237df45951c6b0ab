"""The relaxed ARAP objective, eq 21, and its terms (eqs 19-20).

``cost = sum_i theta_i^2 + mu * gamma_i^2`` over the interior samples, with
``theta_i = phi_ref,i - phi_mod,i`` (eq 19) and
``gamma_i = max(r_ref,i / r_mod,i, r_mod,i / r_ref,i) - 1`` (eq 20). What
the terms need from the reference is computed once (:class:`_Terms`); the
solvers work on the smooth residuals ``theta_i`` and
``s_i = sqrt(mu) sign(l) (exp(|l|) - 1)``, ``l = log r_mod - log r_ref``,
whose squares are the same (:func:`_residuals`). Public: :func:`arap_cost`
(also used by :mod:`laptraj.metrics`), :func:`angle_deviations`,
:func:`ratio_deviations`. Terms next to a degenerate reference segment are
left out (see :mod:`laptraj.solvers.arap.geometry`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from laptraj._validate import check_like, check_points
from laptraj.errors import InputError
from laptraj.solvers.arap.geometry import (
    COLLINEAR_SINE,
    _columns,
    _degenerate_length,
    _edges,
    _turning,
    _wrapped,
)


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
    every: bool = False  # every term kept (``active`` all True)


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
    return _Terms(tol, phi, logs[1:] - logs[:-1], active, sign, bend, signed and d == 2,
                  bool(active.all()))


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
    s = np.copysign(np.expm1(mag), dl)
    s *= sqrt_mu
    if not terms.every:
        theta = np.where(terms.active, theta, 0.0)
        s = np.where(terms.active, s, 0.0)
    return theta, s, (cos, sin, side, dl, mag)


def _cost_and_edges(columns: np.ndarray, terms: _Terms, sqrt_mu: float):
    edges = _edges(columns, terms.tol)
    theta, s, _ = _residuals(
        edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:], edges.lengths[1:],
        terms, sqrt_mu,
    )
    return float(np.dot(theta, theta) + np.dot(s, s)), edges


def _check_pair(points, reference) -> tuple[np.ndarray, np.ndarray]:
    points = check_points(points)
    reference = check_points(reference, "reference")
    check_like(reference, points, "reference", "points")
    return points, reference


def _check_mu(mu) -> float:
    if isinstance(mu, bool) or not isinstance(mu, (int, float, np.floating, np.integer)):
        raise InputError(f"`mu` must be a number, got {mu!r}")
    mu = float(mu)
    if not (math.isfinite(mu) and mu >= 0):
        raise InputError(f"`mu` must be a finite number >= 0, got {mu!r}")
    return mu


def _deviations(points, reference, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    points, reference = _check_pair(points, reference)
    if len(points) < 3:
        return np.zeros(0), np.zeros(0)
    terms = _reference_terms(_wrapped(reference, closed))
    edges = _edges(_columns(_wrapped(points, closed)), terms.tol)
    theta, s, _ = _residuals(
        edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:], edges.lengths[1:],
        terms, 1.0,
    )
    return theta, np.abs(s)


def angle_deviations(points, reference, closed: bool = False) -> np.ndarray:
    """Angle differences ``theta_i`` of eq 19, reference minus modified.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The modified trajectory, d >= 1.
    reference : array-like, shape (n, d)
        The reference trajectory.
    closed : bool
        Both are loops: a term at every sample (n of them, n >= 3).

    Returns
    -------
    ndarray, shape (max(n-2, 0),), or (n,) when closed and n >= 3
        ``theta_i`` in radians; 0 for terms left out (degenerate reference
        segments, see the module docstring).
    """
    return _deviations(points, reference, closed)[0]


def ratio_deviations(points, reference, closed: bool = False) -> np.ndarray:
    """Relative distance differences ``gamma_i`` of eq 20 (always >= 0).

    Parameters
    ----------
    points, reference : array-like, shape (n, d)
        The modified and the reference trajectory, d >= 1.
    closed : bool
        Both are loops: a term at every sample (n of them, n >= 3).

    Returns
    -------
    ndarray, shape (max(n-2, 0),), or (n,) when closed and n >= 3
        ``max(r_ref / r_mod, r_mod / r_ref) - 1``; 0 for terms left out.
    """
    return _deviations(points, reference, closed)[1]


def arap_cost(points, reference, mu: float = 0.1, closed: bool = False) -> float:
    """The relaxed ARAP objective, eq 21: ``sum_i theta_i^2 + mu * gamma_i^2``.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The modified trajectory, d >= 1.
    reference : array-like, shape (n, d)
        The (aligned) reference trajectory.
    mu : float
        Weight of the length-ratio terms (>= 0).
    closed : bool
        Both are loops: the sum runs over every sample ``i = 0 .. n-1``,
        neighbours taken cyclically (the closing segment ``p_0 - p_{n-1}``
        is one of them).

    Returns
    -------
    float
        The cost, summed over the interior samples ``i = 1 .. n-2`` (every
        sample when ``closed``). Terms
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
    terms = _reference_terms(_wrapped(reference, closed))
    return _cost_and_edges(_columns(_wrapped(points, closed)), terms, math.sqrt(mu))[0]


@dataclasses.dataclass
class _Report:
    """A descent's iterations, convergence, final cost and why it stopped."""

    iterations: int = 0
    converged: bool = False
    cost: float = 0.0
    stop: str = "iteration limit"
    #: Levenberg-Marquardt's damping ``lambda`` at the end (relaxed descents): where
    #: a warm-started descent from a nearby start can begin
    #: (:func:`laptraj.solvers.arap.lm._descend`).
    damping: float | None = None
    #: The last damped matrix's factorization ``(lower band, lambda, D)`` when a
    #: descent leaves it in its system's work array (2-D open paths), else None.
    factor: tuple | None = None

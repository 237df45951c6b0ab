"""Geometry of a polyline for relaxed ARAP: edges, turning angles (eq 17), length ratios (eq 18).

The connection vectors ``c_i = p_{i+1} - p_i`` of a trajectory as unit
vectors and lengths (:func:`_edges`), the turning angle between consecutive
ones ``phi = atan2(|c_{i-1} ^ c_i|, c_{i-1} . c_i)`` (eq 17, without
``arccos``, accurate everywhere; :func:`_turning`), the public
:func:`segment_angles` and :func:`length_ratios` (eq 18), and small
vector helpers shared by the solvers.

Degenerate geometry
-------------------
A segment is *degenerate* when its length is at most
``DEGENERATE_FRACTION`` (1e-12) times the total length of the reference.
The angle and ratio terms of every interior sample next to a degenerate
*reference* segment are left out of the cost and of the solvers alike
(a duplicate sample has no direction or length ratio to preserve). In the
modified trajectory, segment lengths are floored at the same threshold, so
the ratio term of a collapsed segment is large but finite and its angle is
taken as 0. Nothing here returns NaN except the public angle and ratio
functions, which mark degenerate segments with it.

Internally, per-term vectors are stored component-major, shape ``(d, m)``:
numpy is an order of magnitude faster on long contiguous rows than on
``(m, 2)`` arrays.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from laptraj._validate import check_points

#: Segments at most this fraction of the reference's length are degenerate.
DEGENERATE_FRACTION = 1e-12

#: Below this sine of the turning angle (d >= 3) the bending direction of the
#: modified trajectory is taken as undefined and a fallback is used. The
#: sine is computed from unit vectors to ~1e-16 absolute, so the direction is
#: good to ~1e-4 rad here; the exact solver needs it on curves that are
#: straight to 1e-9 rad (densely sampled LASA shapes lifted to 3-D).
COLLINEAR_SINE = 1e-12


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
    any_degenerate: bool = True  # False: no degenerate segment (the usual case)


def _edges(columns: np.ndarray, tol: float) -> _Edges:
    """Edges of a trajectory given component-major, shape (d, n)."""
    c = columns[:, 1:] - columns[:, :-1]
    raw = np.sqrt(_dot(c, c))
    degenerate = raw <= tol
    lengths = np.maximum(raw, tol)
    units = c / lengths
    some = bool(degenerate.any())
    if some:
        units[:, degenerate] = 0.0
    return _Edges(units, lengths, degenerate, some)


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


def _wrapped(points: np.ndarray, closed: bool) -> np.ndarray:
    """A closed path (n, d) as the open polyline ``p_{n-1}, p_0, ..., p_{n-1}, p_0``.

    Its n interior samples are the loop's n samples, each with both
    neighbours, and its n + 1 segments are the loop's n (the closing one,
    ``p_0 - p_{n-1}``, at both ends): the terms of eq 21 on it are exactly
    those of the loop. An open path is returned as it is.
    """
    if not closed:
        return points
    return np.concatenate((points[-1:], points, points[:1]))


def _wrapped_columns(columns: np.ndarray) -> np.ndarray:
    """:func:`_wrapped` of a closed path given component-major, shape (d, n) -> (d, n + 2)."""
    return np.concatenate((columns[:, -1:], columns, columns[:, :1]), axis=1)


def _polyline_edges(points, closed: bool = False) -> _Edges | None:
    """The edges of a checked (n, d) trajectory, or None when it has no interior sample."""
    points = check_points(points)
    if len(points) < 3:
        return None
    points = _wrapped(points, closed)
    return _edges(_columns(points), _degenerate_length(points))


def segment_angles(points, closed: bool = False) -> np.ndarray:
    """Turning angle at every interior sample (eq 17), in radians.

    Parameters
    ----------
    points : array-like, shape (n, d)
        A trajectory, d >= 1 (in 1-D every angle is 0 or pi).
    closed : bool
        The path is a loop: every sample is interior (sample 0 between
        ``p_{n-1}`` and ``p_1``), n angles.

    Returns
    -------
    ndarray, shape (max(n-2, 0),), or (n,) when closed and n >= 3
        ``atan2(|c_{i-1} ^ c_i|, c_{i-1} . c_i)`` in ``[0, pi]``; NaN where
        one of the two segments is degenerate (see the module docstring).
    """
    edges = _polyline_edges(points, closed)
    if edges is None:
        return np.zeros(0)
    _, _, phi, _ = _turning(edges.units[:, :-1], edges.units[:, 1:])
    return np.where(edges.degenerate[:-1] | edges.degenerate[1:], np.nan, phi)


def length_ratios(points, closed: bool = False) -> np.ndarray:
    """Ratio of consecutive segment lengths ``|c_i| / |c_{i-1}|`` (eq 18).

    Parameters
    ----------
    points : array-like, shape (n, d)
        A trajectory, any d >= 1.
    closed : bool
        The path is a loop: a ratio at every sample, as :func:`segment_angles`.

    Returns
    -------
    ndarray, shape (max(n-2, 0),), or (n,) when closed and n >= 3
        NaN where one of the two segments is degenerate.
    """
    edges = _polyline_edges(points, closed)
    if edges is None:
        return np.zeros(0)
    ratios = edges.lengths[1:] / edges.lengths[:-1]
    return np.where(edges.degenerate[:-1] | edges.degenerate[1:], np.nan, ratios)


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

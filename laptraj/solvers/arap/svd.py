"""SVD ARAP (method ``"svd"``): the classic local/global iteration on a polyline.

Sorkine and Alexa's as-rigid-as-possible scheme: a rotation per sample
fitted by SVD (Procrustes) to the reference edges around it
(:func:`_fit_rotations`), then the Laplacian system for the positions with
the fixed samples held, tridiagonal on a polyline and solved in closed
form (:func:`_svd_global`). It does not minimize eq 21; it is the baseline
the relaxed methods are compared with.
"""

from __future__ import annotations

import math

import numpy as np

from laptraj.solvers.arap.objective import _Report

#: svd: converged when a round moves no sample by more than this fraction of
#: the reference's path length.
SVD_STEP_TOLERANCE = 2e-4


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
    if report.converged:
        report.stop = "energy is 0"
    while report.iterations < max_iterations and not report.converged:
        report.iterations += 1
        candidate = _svd_global(reference, rotations, fixed_idx, fixed_pos)
        candidate_rotations = _fit_rotations(e, np.diff(candidate, axis=0))
        new_energy = _svd_energy(candidate, reference, candidate_rotations)
        if new_energy > energy:  # only rounding can do this: no progress left
            report.converged, report.stop = True, "energy rose by rounding"
            break
        shift = candidate - points
        moved = math.sqrt(float(np.max(np.sum(shift * shift, axis=1))))
        points, rotations = candidate, candidate_rotations
        report.converged = True
        if energy - new_energy <= tolerance * energy:
            report.stop = "relative decrease at most the tolerance"
        elif new_energy == 0.0:
            report.stop = "energy is 0"
        elif moved <= SVD_STEP_TOLERANCE * length:
            report.stop = "largest move below the step tolerance"
        else:
            report.converged = False
        energy = new_energy
    report.cost = energy
    return points, report

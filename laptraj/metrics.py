"""How far an edited trajectory is from its reference, in numbers.

:func:`compute_metrics` compares an edited trajectory ``P'`` with the
(aligned) reference ``P`` it was made from, sample by sample, and returns a
flat dict of plain Python numbers (or ``None`` where a measure does not
apply), ready for ``json.dumps(..., allow_nan=False)``. The keys are listed
in :data:`METRIC_KEYS`; per-axis timing keys are added for timed
trajectories.

The shape measures are those of the seed paper's relaxed ARAP objective
(eqs 19-21), computed by :mod:`laptraj.solvers.arap` so that the metric and
the optimiser agree term by term; the Laplacian-coordinate deviation uses
the path Laplacian of eq 3 (:mod:`laptraj.stages.laplace`). Hausdorff and
discrete Frechet distances compare the two sample sequences as point sets
and as ordered curves.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np

from laptraj._validate import check_like, check_points, check_scale, check_targets, sample_indices
from laptraj.errors import InputError, LaptrajRuntimeWarning

#: Default cost guard of :func:`discrete_frechet` in :func:`compute_metrics`:
#: the dynamic program visits ``n * m`` cells, about 70 ns each (25e6 cells,
#: i.e. 5000 samples against 5000, take about 2 s).
FRECHET_MAX_CELLS = 25_000_000

#: The keys of :func:`compute_metrics` that are always present, with their meaning.
METRIC_KEYS: dict[str, str] = {
    "samples": "number of samples n",
    "constraints": "number of constrained samples k",
    "constraint_error_max": "largest distance of a constrained sample from its target (after "
                            "resampling: of a target from the result's polyline)",
    "constraint_error_rms": "root mean square distance of the constrained samples from "
                            "their targets",
    "angle_deviation_rms": "RMS of the turning-angle differences theta_i (eq 19), radians",
    "angle_deviation_max": "largest |theta_i| (eq 19), radians",
    "length_deviation_rms": "RMS of the relative-length differences gamma_i (eq 20)",
    "length_deviation_max": "largest gamma_i (eq 20)",
    "arap_cost": "relaxed ARAP objective sum theta_i^2 + mu gamma_i^2 (eq 21)",
    "mu": "the mu used for arap_cost",
    "laplacian_deviation_rms": "RMS over samples of |L P' - L P| (differential coordinates, "
                               "eq 2)",
    "laplacian_deviation_max": "largest |L P' - L P| of a sample",
    "path_length": "polyline length of the result",
    "reference_path_length": "polyline length of the reference",
    "path_length_ratio": "path_length / reference_path_length",
    "hausdorff": "symmetric Hausdorff distance between the two sample sets",
    "frechet": "discrete Frechet distance between the two sample sequences",
    "max_displacement": "largest distance |p'_i - p_i| of a sample from its reference",
    "max_displacement_index": "the sample where max_displacement occurs",
    "comparison": "how result samples were matched to reference samples: 'sample by sample', "
                  "or by arc-length resampling when the sample counts differ",
    "duration": "t[-1] - t[0] of the result, seconds (timed results only)",
    "derivatives": "where velocities and accelerations come from: 'columns' (v_*, a_* "
                   "columns) or 'finite-differences' (of the t column)",
}

#: Keys added when the original input (before ``align``) is given; ``{axis}`` is
#: the coordinate's name.
ORIGINAL_KEYS: dict[str, str] = {
    "original_displacement_max": "largest distance |p'_i - q_i| of a sample from the same "
                                 "sample of the original input q (before align)",
    "original_displacement_rms": "RMS over samples of |p'_i - q_i|",
    "alignment_scale": "scale factor of the alignment (1: none)",
    "alignment_rotation_deg": "rotation of the alignment, degrees (2-D: signed, "
                              "counter-clockwise; else the largest angle of its planes)",
    "alignment_translation_{axis}": "translation of the alignment along the axis",
}

#: Per-axis keys of timed results; ``{axis}`` is the coordinate's name.
AXIS_KEYS: dict[str, str] = {
    "peak_velocity_{axis}": "largest |velocity| along the axis",
    "peak_acceleration_{axis}": "largest |acceleration| along the axis",
}


# ----------------------------------------------------------- distances


def hausdorff_distance(p, q) -> float:
    """Symmetric Hausdorff distance between two point sets.

    ``max(max_i min_j |p_i - q_j|, max_j min_i |p_i - q_j|)``, by k-d tree
    nearest-neighbour queries: O((n + m) log(n + m)).

    Parameters
    ----------
    p : array-like, shape (n, d)
    q : array-like, shape (m, d)

    Returns
    -------
    float
    """
    from scipy.spatial import cKDTree

    p, q = _pair_of_sets(p, q)
    forward, _ = cKDTree(q).query(p)
    backward, _ = cKDTree(p).query(q)
    return float(max(forward.max(), backward.max()))


def discrete_frechet(p, q, *, max_cells: int | None = None) -> float:
    """Discrete Frechet distance between two sample sequences (Eiter and Mannila).

    The smallest "leash length" over all monotone couplings of the two
    sequences that start at both first samples and end at both last
    samples. The dynamic program visits all ``n * m`` cells, one
    anti-diagonal at a time (vectorized): O(n m) time, O(n + m) memory.

    Parameters
    ----------
    p : array-like, shape (n, d)
    q : array-like, shape (m, d)
    max_cells : int, optional
        Refuse problems with more than this many cells.

    Returns
    -------
    float

    Raises
    ------
    InputError
        Bad shapes, or ``n * m > max_cells``.
    """
    p, q = _pair_of_sets(p, q)
    if len(p) > len(q):  # the distance is symmetric; walk the shorter side
        p, q = q, p
    n, m = len(p), len(q)
    if max_cells is not None and n * m > max_cells:
        raise InputError(f"discrete Frechet distance of {n} x {m} samples exceeds the limit "
                         f"of {max_cells} cells")
    # Diagonal k holds cells (i, k - i); position i + 1 of a buffer is cell i and
    # position 0 stays inf, so the predecessor i - 1 of i = 0 reads as unreachable.
    prev2 = np.full(n + 1, np.inf)
    prev = np.full(n + 1, np.inf)
    cur = np.full(n + 1, np.inf)
    for k in range(n + m - 1):
        lo, hi = max(0, k - m + 1), min(n - 1, k)
        i = np.arange(lo, hi + 1)
        gap = p[i] - q[k - i]
        dist = np.sqrt(np.einsum("ij,ij->i", gap, gap))
        cur.fill(np.inf)
        if k == 0:
            cur[1] = dist[0]
        else:
            # (i, j-1) and (i-1, j) lie on diagonal k-1, (i-1, j-1) on k-2.
            best = np.minimum(np.minimum(prev[lo + 1:hi + 2], prev[lo:hi + 1]),
                              prev2[lo:hi + 1])
            cur[lo + 1:hi + 2] = np.maximum(dist, best)
        prev2, prev, cur = prev, cur, prev2
    return float(prev[n])


def path_length(points, closed: bool = False) -> float:
    """Length of the polyline through the samples, shape ``(n, d)`` in (``closed``: of
    the loop, the closing segment from the last sample to the first included)."""
    points = np.asarray(points, dtype=float)
    if closed:
        points = np.vstack((points, points[:1]))
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def resample_by_arc_length(points, fractions) -> np.ndarray:
    """Points at given fractions of a polyline's arc length.

    Parameters
    ----------
    points : array-like, shape (m, d)
        The polyline, m >= 2.
    fractions : array-like, shape (n,)
        Values in [0, 1]: 0 is the first sample, 1 the last.

    Returns
    -------
    ndarray, shape (n, d)
        Linear interpolation between the samples that bracket each fraction;
        a polyline of zero length gives its first sample everywhere.
    """
    points = np.asarray(points, dtype=float)
    fractions = np.clip(np.asarray(fractions, dtype=float), 0.0, 1.0)
    arc = arc_fractions(points)
    if arc[-1] == 0.0:
        return np.repeat(points[:1], len(fractions), axis=0)
    # Where arc repeats (duplicate samples) take the last of the duplicates.
    upper = np.clip(np.searchsorted(arc, fractions, side="left"), 1, len(points) - 1)
    lower = upper - 1
    span = arc[upper] - arc[lower]
    weight = np.where(span > 0, (fractions - arc[lower]) / np.where(span > 0, span, 1.0), 1.0)
    return points[lower] + weight[:, None] * (points[upper] - points[lower])


def arc_fractions(points) -> np.ndarray:
    """Cumulative arc length of each sample over the total, shape (n,) (zeros if 0)."""
    points = np.asarray(points, dtype=float)
    arc = np.zeros(len(points))
    np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1), out=arc[1:])
    return arc / arc[-1] if arc[-1] > 0 else arc


def _pair_of_sets(p, q) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if p.ndim != 2 or q.ndim != 2 or p.shape[1] != q.shape[1] or not len(p) or not len(q):
        raise InputError(f"Expected two point sets of shapes (n, d) and (m, d), n, m >= 1, "
                         f"got {p.shape} and {q.shape}")
    return p, q


# -------------------------------------------------------------- timing


def split_timed_columns(columns: Sequence[str], table, names: Sequence[str], source: str):
    """Pick coordinates and optional ``v_*``/``a_*`` columns out of a table.

    A timed trajectory (as written by ``retime``) has, besides ``t``, the
    coordinates, ``v_<name>`` and ``a_<name>`` for each coordinate name.

    Parameters
    ----------
    columns : sequence of str
        Column names of ``table`` (the time column excluded).
    table : array-like, shape (n, len(columns))
    names : sequence of str, length d
        The coordinate names expected (the reference's).
    source : str
        Names the input in messages.

    Returns
    -------
    points : ndarray, shape (n, d)
    velocities, accelerations : ndarray, shape (n, d), or None
        None when the columns are absent.

    Raises
    ------
    InputError
        A coordinate missing, derivative columns for only some axes, or a
        column that is neither.
    """
    columns = list(columns)
    table = np.asarray(table, dtype=float)
    missing = [c for c in names if c not in columns]
    if missing:
        raise InputError(f"{source}: has no column {missing[0]!r} (expected the reference's "
                         f"coordinates {', '.join(names)}; found {', '.join(columns)})")
    derived = {}
    for prefix in ("v_", "a_"):
        wanted = [prefix + c for c in names]
        present = [w for w in wanted if w in columns]
        if present and len(present) != len(wanted):
            absent = [w for w in wanted if w not in columns]
            raise InputError(f"{source}: has {present[0]!r} but no {absent[0]!r}")
        derived[prefix] = table[:, [columns.index(w) for w in wanted]] if present else None
    known = set(names) | {p + c for p in ("v_", "a_") for c in names}
    extra = [c for c in columns if c not in known]
    if extra:
        raise InputError(f"{source}: unexpected column {extra[0]!r} (expected the reference's "
                         f"coordinates {', '.join(names)}, optionally with v_* and a_* columns)")
    points = table[:, [columns.index(c) for c in names]]
    return points, derived["v_"], derived["a_"]


def derivatives(points, times, velocities=None, accelerations=None):
    """Velocities and accelerations of a timed trajectory.

    Given columns are used as they are; missing ones come from second-order
    finite differences (``numpy.gradient``, non-uniform spacing allowed, also
    second order at the ends): velocity from the positions, acceleration
    from the velocity. They are exact for quadratic motion.

    Parameters
    ----------
    points : array-like, shape (n, d)
    times : array-like, shape (n,)
        Strictly increasing.
    velocities, accelerations : array-like, shape (n, d), optional

    Returns
    -------
    velocities, accelerations : ndarray, shape (n, d)
    """
    points = np.asarray(points, dtype=float)
    times = np.asarray(times, dtype=float)
    if times.shape != (len(points),):
        raise InputError(f"Expected `times` with shape ({len(points)},), got {times.shape}")
    if len(points) < 2 or np.any(np.diff(times) <= 0):
        raise InputError("`times` must increase strictly and have at least 2 samples")
    for name, given in (("velocities", velocities), ("accelerations", accelerations)):
        if given is not None and np.shape(given) != points.shape:
            raise InputError(f"Expected `{name}` with shape {points.shape}, "
                             f"got {np.shape(given)}")
    order: Literal[1, 2] = 2 if len(points) >= 3 else 1
    v = (np.gradient(points, times, axis=0, edge_order=order) if velocities is None
         else np.asarray(velocities, dtype=float))
    a = (np.gradient(v, times, axis=0, edge_order=order) if accelerations is None
         else np.asarray(accelerations, dtype=float))
    return v, a


# ------------------------------------------------------------- metrics


def compute_metrics(
    reference,
    result,
    indices=(),
    targets=None,
    *,
    mu: float = 0.1,
    times=None,
    velocities=None,
    accelerations=None,
    axes: Sequence[str] | None = None,
    laplacian_weights: str = "uniform",
    frechet_max_cells: int | None = FRECHET_MAX_CELLS,
    original=None,
    alignment=None,
    resample: bool = False,
    closed: bool = False,
) -> dict[str, Any]:
    """Every measure of how far ``result`` is from ``reference``.

    Parameters
    ----------
    reference : array-like, shape (n, d)
        The aligned reference (what the edit started from).
    result : array-like, shape (n, d)
        The edited trajectory, sample ``i`` corresponding to reference sample ``i``.
    indices : array-like of int, shape (k,)
        Constrained samples (negative values count from the end).
    targets : array-like, shape (k, d), optional
        Their targets; needed when ``k > 0``.
    mu : float
        Weight of the length terms in ``arap_cost`` (eq 21).
    times : array-like, shape (n,), optional
        The result's time column; adds ``duration`` and per-axis peaks.
    velocities, accelerations : array-like, shape (n, d), optional
        The result's ``v_*`` / ``a_*`` columns; finite differences of
        ``times`` are used for those not given.
    axes : sequence of str, length d, optional
        Coordinate names for the per-axis keys (default ``x0, x1, ...``).
    laplacian_weights : {"uniform", "scale"}
        Weights of the path Laplacian (eq 3) built from the reference.
    frechet_max_cells : int or None
        ``frechet`` is ``None`` (with a warning) when ``n * n`` exceeds this.
    original : array-like, shape (n, d), optional
        The original input (before ``align``): adds ``original_displacement_*``.
    alignment : Similarity, optional
        The transform ``align`` applied: adds ``alignment_*`` (an identity
        transform when the reference was not aligned).
    resample : bool
        A result with another number of samples (``(m, d)``, a retimed
        output) is resampled by arc length onto the reference's samples:
        sample ``i`` of the reference, at fraction ``s_i`` of its arc length,
        is matched with the point at fraction ``s_i`` of the result's
        (``comparison`` says so). Constraint errors are then the distances
        of the targets from the result's polyline, and timing keys use the
        result as given. Without it, different sample counts are an error.
    closed : bool
        Both are loops (``closed: true``): the angle, length and ``arap_cost``
        measures have a term at every sample (neighbours taken cyclically),
        the Laplacian is the cycle's, path lengths include the closing
        segment ``p[0] - p[n-1]``, and resampling runs around the loop (a
        timed lap that ends at its first sample is matched to the
        reference's samples along the whole loop).

    Returns
    -------
    dict
        Keys of :data:`METRIC_KEYS` (values float, int, str or None, never
        NaN or inf), then those of :data:`ORIGINAL_KEYS` for ``original`` and
        ``alignment``, plus ``peak_velocity_<axis>`` and
        ``peak_acceleration_<axis>`` when ``times`` is given. Angle and
        length measures need ``d >= 2`` and ``n >= 3`` (else None); they
        are taken over the interior samples, with terms next to a duplicate
        reference sample counting as 0 (as in :func:`~laptraj.solvers.arap.arap_cost`).

    Raises
    ------
    InputError
        Shapes that do not match, non-finite values, bad indices or ``mu``.
    """
    reference = _points(reference, "reference")
    timed_result = _points(result, "result")
    result, comparison = _matched(reference, timed_result, resample, closed)
    n, d = reference.shape
    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    out["samples"] = n
    out["comparison"] = comparison
    out.update(_constraint_errors(result, indices, targets,
                                  None if timed_result is result else timed_result))
    out.update(_shape_measures(result, reference, mu, laplacian_weights, closed))
    out["path_length"] = path_length(result, closed)
    out["reference_path_length"] = path_length(reference, closed)
    if out["reference_path_length"] > 0:
        out["path_length_ratio"] = out["path_length"] / out["reference_path_length"]
    out["hausdorff"] = hausdorff_distance(result, reference)
    if frechet_max_cells is None or n * n <= frechet_max_cells:
        out["frechet"] = discrete_frechet(result, reference)
    else:
        warnings.warn(f"frechet left out: {n} x {n} samples exceed {frechet_max_cells} cells",
                      LaptrajRuntimeWarning, stacklevel=2)
    shift = np.linalg.norm(result - reference, axis=1)
    out["max_displacement_index"] = int(np.argmax(shift))
    out["max_displacement"] = float(shift[out["max_displacement_index"]])

    axes = [f"x{j}" for j in range(d)] if axes is None else list(axes)
    if len(axes) != d:
        raise InputError(f"Expected {d} axis names, got {len(axes)}")
    if original is not None:
        out.update(_from_original(result, original, alignment, axes))
    if times is not None:
        out.update(_timing(timed_result, times, velocities, accelerations, axes))
    return _strict(out)


def _matched(reference: np.ndarray, result: np.ndarray, resample: bool, closed: bool = False):
    """``(result, comparison)``: the result sample by sample, or resampled by arc length
    (``closed``: along the whole loop, the closing segment included)."""
    if resample and result.shape[1] == reference.shape[1] and len(result) != len(reference):
        comparison = (f"arc-length resampling of the result's {len(result)} samples onto the "
                      f"reference's {len(reference)}")
        loop = np.vstack((reference, reference[:1])) if closed else reference
        fractions = arc_fractions(loop)[: len(reference)]
        return resample_by_arc_length(result, fractions), comparison
    if result.shape != reference.shape:
        raise InputError(f"the result has {len(result)} samples of {result.shape[1]} "
                         f"coordinates, the reference {len(reference)} of {reference.shape[1]}; "
                         "metrics compare sample by sample")
    return result, "sample by sample"


def _shape_measures(result: np.ndarray, reference: np.ndarray, mu: float,
                    laplacian_weights: str, closed: bool = False) -> dict[str, Any]:
    """Angle and length deviations, eq 21's cost (d >= 2, n >= 3) and the Laplacian deviation
    (``closed``: the loop's terms and the cycle Laplacian)."""
    from laptraj.solvers import arap as arap_module
    from laptraj.stages.laplace import laplacian_matrix

    out: dict[str, Any] = {}
    n, d = reference.shape
    if d >= 2 and n >= 3:
        theta = arap_module.angle_deviations(result, reference, closed)
        gamma = arap_module.ratio_deviations(result, reference, closed)
        out["angle_deviation_rms"], out["angle_deviation_max"] = _rms_max(theta)
        out["length_deviation_rms"], out["length_deviation_max"] = _rms_max(gamma)
        out["arap_cost"] = arap_module.arap_cost(result, reference, mu, closed)
    out["mu"] = float(mu)
    if closed and n >= 3:
        from laptraj.solvers.constrained import coefficients
        from laptraj.solvers.qp import laplacian_operator

        a, b = coefficients(reference, laplacian_weights, True)
        operator = laplacian_operator(a, b, np.ones(n, dtype=bool), True)
    else:
        operator = laplacian_matrix(reference, laplacian_weights)
    delta = np.asarray(operator @ (result - reference))
    out["laplacian_deviation_rms"], out["laplacian_deviation_max"] = _rms_max(
        np.linalg.norm(delta, axis=1))
    return out


def _from_original(result: np.ndarray, original, alignment, axes) -> dict[str, Any]:
    """How far the result moved from the recording, and the alignment itself."""
    original = _points(original, "original")
    check_like(original, result, "original", "result")
    shift = np.linalg.norm(result - original, axis=1)
    rms, largest = _rms_max(shift)
    out: dict[str, Any] = {"original_displacement_max": largest, "original_displacement_rms": rms}
    if alignment is not None:
        figures = alignment.figures()
        out["alignment_scale"] = figures["scale"]
        out["alignment_rotation_deg"] = figures["rotation_deg"]
        for name, value in zip(axes, figures["translation"], strict=True):
            out[f"alignment_translation_{name}"] = float(value)
    return out


def _points(value, name: str) -> np.ndarray:
    points = check_points(value, name, min_samples=2)
    check_scale(points, "measured", "measuring")
    return points


def _constraint_errors(result: np.ndarray, indices, targets, path=None) -> dict[str, Any]:
    n, d = result.shape
    idx = sample_indices(indices, n, "constraint")
    out: dict[str, Any] = {"constraints": int(idx.size)}
    if idx.size == 0:
        return out
    tg = check_targets(targets, idx.size, d)
    if path is None:
        error = np.linalg.norm(result[idx] - tg, axis=1)
    else:
        error = np.array([distance_to_polyline(path, target) for target in tg])
    out["constraint_error_rms"], out["constraint_error_max"] = _rms_max(error)
    return out


def distance_to_polyline(points, point) -> float:
    """Distance from ``point`` (d,) to the nearest point of the polyline ``points`` (m, d)."""
    points = np.asarray(points, dtype=float)
    start, step = points[:-1], np.diff(points, axis=0)
    if not len(step):
        return float(np.linalg.norm(points[0] - point))
    length2 = np.einsum("ij,ij->i", step, step)
    along = np.einsum("ij,ij->i", point - start, step) / np.where(length2 > 0, length2, 1.0)
    nearest = start + np.clip(along, 0.0, 1.0)[:, None] * step
    return float(np.min(np.linalg.norm(nearest - point, axis=1)))


def _timing(result, times, velocities, accelerations, axes) -> dict[str, Any]:
    d = result.shape[1]
    axes = [f"x{j}" for j in range(d)] if axes is None else list(axes)
    if len(axes) != d:
        raise InputError(f"Expected {d} axis names, got {len(axes)}")
    times = np.asarray(times, dtype=float)
    v, a = derivatives(result, times, velocities, accelerations)
    out: dict[str, Any] = {
        "duration": float(times[-1] - times[0]),
        "derivatives": "columns" if velocities is not None and accelerations is not None
        else "finite-differences",
    }
    for j, name in enumerate(axes):
        out[f"peak_velocity_{name}"] = float(np.max(np.abs(v[:, j])))
    for j, name in enumerate(axes):
        out[f"peak_acceleration_{name}"] = float(np.max(np.abs(a[:, j])))
    return out


def _rms_max(values: np.ndarray) -> tuple[float | None, float | None]:
    values = np.abs(np.asarray(values, dtype=float))
    if values.size == 0:
        return None, None
    return float(np.sqrt(np.mean(values**2))), float(values.max())


def _strict(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Plain Python values; a non-finite float becomes None (strict JSON)."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if isinstance(value, (float, np.floating)):
            value = float(value) if math.isfinite(value) else None
        elif isinstance(value, np.integer):
            value = int(value)
        out[key] = value
    return out

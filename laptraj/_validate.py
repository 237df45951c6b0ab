"""Input checks shared by the library's public functions.

Each check converts its argument (``np.asarray``), checks shape, dtype,
range and finiteness, and raises :class:`~laptraj.errors.InputError` or
:class:`~laptraj.errors.ConstraintError` with a message that names the
argument and says what was expected and what was given.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from laptraj.errors import ConstraintError, InputError, excerpt

#: The coordinates the solvers and measures accept: squared distances, velocities and
#: accelerations of such paths stay finite and far from the smallest normal float.
MAX_COORDINATE = 1e100
MIN_EXTENT = 1e-100
#: A path spanning less than this fraction of its largest coordinate has steps lost to
#: rounding (about 4500 units in the last place).
MIN_RELATIVE_EXTENT = 1e-12


def number(value: Any, where: str) -> float:
    """A finite number read from a file (YAML, a constraint entry) as a float.

    Raises
    ------
    InputError
        Naming ``where``, for a value that is not a number (a boolean
        included) or not finite.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {excerpt(value)}")
    try:
        out = float(value)
    except OverflowError:  # an integer beyond the float range (YAML reads 400 digits as one)
        out = math.inf
    if not math.isfinite(out):
        raise InputError(f"{where}: expected a finite number, got {excerpt(value)}")
    return out


def check_scale(points: np.ndarray, done: str, doing: str) -> None:
    """Refuse finite coordinates whose scale the computation cannot represent.

    Accepted: coordinates within +-1e100, a path spanning at least 1e-100 and
    at least 1e-12 of its largest coordinate (a path of one point is left to
    the caller). Beyond these, squares overflow or underflow, or the steps
    are lost to rounding, and every sample would look like the first.
    ``done``/``doing``: the words for the message ("retimed", "retiming").
    """
    largest = float(np.max(np.abs(points)))
    if largest > MAX_COORDINATE:
        raise InputError(
            f"coordinates as large as {largest:.3g} cannot be {done} (squared distances "
            f"overflow); {doing} accepts coordinates within +-{MAX_COORDINATE:.0e}: rescale the "
            "units")
    extent = float(np.max(np.ptp(points, axis=0)))
    if extent == 0:
        return
    if extent < MIN_EXTENT:
        raise InputError(
            f"the path spans only {extent:.3g} (its steps underflow); {doing} accepts paths "
            f"spanning at least {MIN_EXTENT:.0e}: rescale the units")
    if extent < MIN_RELATIVE_EXTENT * largest:
        raise InputError(
            f"the path spans only {extent:.3g} at coordinates as large as {largest:.3g}: its "
            f"steps are lost to rounding; {doing} accepts paths spanning at least "
            f"{MIN_RELATIVE_EXTENT:.0e} of their largest coordinate: subtract an offset")


def check_time_scale(points: np.ndarray, times: np.ndarray, doing: str) -> None:
    """Refuse a (finite, strictly increasing) time column the timing cannot represent.

    Accepted: times within +-1e100 s, steps of at least 1e-100 s, and a
    recorded speed (a segment's length over its step) of at most 1e100 per
    second; beyond these the splines' velocities and accelerations overflow.
    ``doing``: the word for the message ("retiming").
    """
    largest = float(np.max(np.abs(times)))
    if largest > MAX_COORDINATE:
        i = int(np.argmax(np.abs(times)))
        raise InputError(
            f"sample {i} has t = {float(times[i])!r}: {doing} accepts times within "
            f"+-{MAX_COORDINATE:.0e} s (their powers overflow beyond): rescale the units")
    steps = np.diff(times)
    i = int(np.argmin(steps))
    if steps[i] < MIN_EXTENT:
        raise InputError(
            f"sample {i + 1} comes only {float(steps[i]):.3g} s after sample {i}: {doing} "
            f"accepts time steps of at least {MIN_EXTENT:.0e} s (velocities overflow below): "
            "rescale the units")
    speeds = np.sqrt(np.sum(np.diff(points, axis=0) ** 2, axis=1)) / steps
    i = int(np.argmax(speeds))
    if speeds[i] > MAX_COORDINATE:
        raise InputError(
            f"the path moves at {float(speeds[i]):.3g} per second from sample {i} to sample "
            f"{i + 1}: {doing} accepts recorded speeds up to {MAX_COORDINATE:.0e} (the "
            "accelerations overflow beyond): rescale the units")


def has_duplicates(index: np.ndarray) -> bool:
    """Whether a 1-D integer array repeats a value.

    A sort instead of ``np.unique``, whose first call imports ``numpy.ma``
    (tens of milliseconds of start-up for every ``laptraj edit``).
    """
    ordered = np.sort(index)
    return bool(np.any(ordered[1:] == ordered[:-1]))


def unique_sorted(index: np.ndarray) -> np.ndarray:
    """The sorted distinct values of a 1-D array (``np.unique`` without numpy.ma)."""
    ordered = np.sort(index)
    if ordered.size == 0:
        return ordered
    keep = np.ones(ordered.size, dtype=bool)
    keep[1:] = ordered[1:] != ordered[:-1]
    return ordered[keep]


def sample_indices(values, n: int, name: str) -> np.ndarray:
    """Sample indices of an ``n``-sample trajectory as an int array; -1 is the last sample.

    The one rule for every index the library takes: integers in ``-n .. n-1``,
    negative ones counting from the end (as in constraint files).

    Raises
    ------
    InputError
        Indices that are not integers.
    ConstraintError
        An index outside ``-n .. n-1``.
    """
    index = np.asarray(values).ravel()
    if index.size == 0:
        return np.zeros(0, dtype=np.intp)
    if index.dtype.kind not in "iu":  # np.issubdtype(dtype, np.integer), without its cost
        raise InputError(f"{name} indices must be integers, got dtype {index.dtype}")
    if int(index.min()) >= 0 and int(index.max()) < n:  # the usual case: one copy
        return index.astype(np.intp)
    bad = index[(index < -n) | (index >= n)]
    if bad.size:
        raise ConstraintError(
            f"{name} index {int(bad[0])} is out of range: expected {-n} <= index < {n}"
        )
    index = index.astype(np.intp)
    return np.where(index < 0, index + n, index)


def constraint_weights(values, k: int) -> np.ndarray:
    """Per-constraint weights ``(k,)``: ones when None, else positive finite numbers."""
    if values is None:
        return np.ones(k)
    weights = np.asarray(values, dtype=float).ravel()
    if weights.shape != (k,):
        raise InputError(f"Expected {k} constraint weights, got {weights.size}")
    if not (np.all(np.isfinite(weights)) and np.all(weights > 0)):
        raise InputError("constraint weights must be positive finite numbers")
    return weights


def check_fixed(fixed, n: int) -> np.ndarray:
    """Held sample indices as a sorted unique int array (:func:`sample_indices`)."""
    return unique_sorted(sample_indices(fixed, n, "`fixed`"))


def real_array(value, name: str, copy: bool = False) -> np.ndarray:
    """``value`` as a float array; text, objects or complex numbers are an InputError
    (a cast would raise a bare ValueError or TypeError, or drop an imaginary part)."""
    if getattr(getattr(value, "dtype", None), "kind", "") == "c":
        raise InputError(f"{name} must hold real numbers, got dtype {value.dtype}")
    try:
        return np.array(value, dtype=float) if copy else np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must hold real numbers ({str(exc).splitlines()[0][:80]})") \
            from None


def check_points(value, name: str = "points", *, min_samples: int = 0,
                 copy: bool = False, finite: bool = True) -> np.ndarray:
    """``value`` as a float array of shape ``(n, d)``, ``n >= min_samples``, ``d >= 1``,
    every value finite (a new array when ``copy``).

    The one check of a trajectory given as an array (stages, solvers, measures,
    retime); ``name`` is the argument the messages name. ``finite=False``
    leaves the values to a caller that checks them later (the closed-form
    Laplacian solve checks its result, which is finite exactly when the input is).
    """
    array = real_array(value, f"`{name}`", copy)
    no_columns = array.ndim == 2 and array.shape[1] < 1
    if array.ndim != 2 or no_columns or len(array) < min_samples:
        need = f", n >= {min_samples}" if min_samples else ""
        need += ", d >= 1" if no_columns else ""
        raise InputError(f"Expected `{name}` with shape (n, d){need}, got shape {array.shape}")
    if not finite:
        return array
    # A sum is one fast pass: finite means every value is (it overflows only for huge
    # finite values, which the row search then clears).
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.add.reduce(array, axis=None)
    if not np.isfinite(total):
        bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
        if bad.size:
            raise InputError(f"`{name}` contains a non-finite value in row {bad[0]}")
    return array


def check_like(value: np.ndarray, like: np.ndarray, name: str, like_name: str) -> None:
    """Refuse ``value`` unless it has the shape of ``like`` (two checked trajectories)."""
    if value.shape != like.shape:
        raise InputError(f"Expected `{name}` with the shape of `{like_name}` {like.shape}, "
                         f"got shape {value.shape}")


def check_targets(targets, k: int, d: int) -> np.ndarray:
    """Target positions ``(k, d)`` as a finite float array."""
    targets = real_array(targets, "targets")
    if targets.shape != (k, d):
        raise InputError(f"Expected targets with shape ({k}, {d}), got shape {targets.shape}")
    if not np.all(np.isfinite(targets)):
        raise InputError("targets contain non-finite values")
    return targets


def check_problem(points, indices, targets, stage: str, min_samples: int = 2, *,
                  finite: bool = True):
    """Validate ``points (n, d)``, unique integer ``indices (k,)`` and ``targets (k, d)``,
    all finite and k >= 1; return them as arrays, negative indices counted from the end
    (:func:`sample_indices`).

    ``stage`` names the caller in the "needs at least one constraint" message;
    ``finite=False``: the values of ``points`` are left to the caller
    (:func:`check_points`).
    """
    points = check_points(points, min_samples=min_samples, finite=finite)
    indices = np.asarray(indices).ravel()
    if indices.size == 0:
        raise ConstraintError(f"{stage} needs at least one constraint, got none")
    indices = sample_indices(indices, len(points), "constraint")
    if has_duplicates(indices):
        raise ConstraintError("constraint indices must be unique")
    return points, indices, check_targets(targets, len(indices), points.shape[1])

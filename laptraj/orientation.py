"""Orientation editing: unit quaternions along a path.

Quaternions are arrays of shape ``(..., 4)`` in the scalar-last order
``(x, y, z, w)`` (the ROS and scipy convention); ``q`` and ``-q`` are the same
rotation. Rotation vectors are ``(..., 3)`` arrays ``angle * axis``.

The rotational objective
------------------------
For a reference orientation path ``R_0, ..., R_{n-1}`` and an edited path
``R'_i``, let ``a_i = R_i^T R_{i+1}`` and ``a'_i = R'_i^T R'_{i+1}`` be the
relative rotations between neighbours. The orientation edit minimises::

    E(R') = sum_{i=0}^{n-2} ||log(a_i^T a'_i)||^2

(the squared angle by which each recorded relative rotation changes), with
``R'_c = T_c`` exactly at every orientation-constrained sample ``c``.

Writing the edit as a world-frame (left) correction ``D_i = R'_i R_i^T``,
``a_i^T a'_i = R_{i+1}^T (D_i^T D_{i+1}) R_{i+1}`` is a conjugate of
``D_i^T D_{i+1}`` and has the same angle, so
``E = sum_i dist(D_i, D_{i+1})^2`` with ``dist`` the geodesic (angle) distance
on SO(3) and ``D_c = T_c R_c^T`` fixed. Between two consecutive constrained
samples ``a < b`` (``m = b - a`` steps), the triangle inequality and
Cauchy-Schwarz give ``sum d_k^2 >= (sum d_k)^2 / m >= dist(D_a, D_b)^2 / m``,
with equality exactly when the ``D_i`` are equally spaced on a shortest
geodesic from ``D_a`` to ``D_b``: spherical linear interpolation (SLERP) of
the correction in the sample index. Before the first and after the last
constraint the correction is constant (zero cost). So the global optimum of
``E`` is known in closed form and costs O(n); when the two corrections at
the ends of a stretch differ by exactly 180 degrees there are two shortest
geodesics and either is an optimum.

A body-frame correction ``R'_i = R_i exp(w_i)`` with ``w`` interpolated
linearly is not the optimum: it conjugates the recorded increments (on the
50-degree goal rotation of ``samples/pose.csv`` it gives 2.05e-3 rad RMS
against the optimal 8.74e-4).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from laptraj._validate import has_duplicates
from laptraj.errors import InputError

#: Input quaternions whose norm differs from 1 by more than this are refused
#: (unless normalisation is asked for).
UNIT_TOLERANCE = 1e-6

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


# ------------------------------------------------------------ quaternion algebra


def _components(q) -> np.ndarray:
    """``q`` as a component-major array ``(4, ...)`` (contiguous rows for speed)."""
    q = np.asarray(q, dtype=float)
    if q.ndim <= 2:  # .T is moveaxis for these, without its per-call cost on small inputs
        return np.ascontiguousarray(q.T)
    return np.ascontiguousarray(np.moveaxis(q, -1, 0))


def _stacked(out: np.ndarray) -> np.ndarray:
    """A component-major ``(k, ...)`` array as ``(..., k)``.

    The result is a view: its rows are strided, its columns contiguous, which
    is the layout the component-wise kernels read fastest.
    """
    return out.T if out.ndim <= 2 else np.moveaxis(out, 0, -1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sum over the last axis of ``a * b``, component by component."""
    out = a[..., 0] * b[..., 0]
    for j in range(1, a.shape[-1]):
        out += a[..., j] * b[..., j]
    return out


def multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of scalar-last quaternions (broadcasting)."""
    ax, ay, az, aw = _components(a)
    bx, by, bz, bw = _components(b)
    # grouped so that q * conj(q) has an exactly zero vector part
    return _stacked(np.stack(np.broadcast_arrays(
        (aw * bx + ax * bw) + (ay * bz - az * by),
        (aw * by + ay * bw) + (az * bx - ax * bz),
        (aw * bz + az * bw) + (ax * by - ay * bx),
        (aw * bw - ax * bx) - (ay * by + az * bz),
    )))


def conjugate(q) -> np.ndarray:
    """The inverse rotation of unit quaternions ``q``."""
    out = np.array(q, dtype=float, copy=True)
    out[..., :3] *= -1
    return out


def log(q) -> np.ndarray:
    """Rotation vectors of unit quaternions, angles in ``[0, pi]``.

    Uses ``angle = 2 atan2(|v|, |w|)``, accurate for small and large angles.
    """
    x, y, z, w = _components(q)
    sign = np.where(w < 0, -1.0, 1.0)
    s = np.sqrt(x * x + y * y + z * z)
    angle = 2.0 * np.arctan2(s, np.abs(w))
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = sign * np.where(s > 0, angle / np.where(s > 0, s, 1.0), 2.0)
    return _stacked(np.stack((x * factor, y * factor, z * factor)))


def exp(rotvec) -> np.ndarray:
    """Unit quaternions of rotation vectors (``exp(0)`` is exactly the identity)."""
    x, y, z = _components(rotvec)
    angle = np.sqrt(x * x + y * y + z * z)
    # sin(angle / 2) / angle, without a division at zero
    factor = 0.5 * np.sinc(angle / (2.0 * np.pi))
    return _stacked(np.stack((x * factor, y * factor, z * factor, np.cos(0.5 * angle))))


def angle_between(p, q) -> np.ndarray:
    """Rotation angle of ``p^-1 q``, in ``[0, pi]`` (accurate near 0 and pi)."""
    x, y, z, w = _components(multiply(conjugate(p), q))
    return 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), np.abs(w))


def make_continuous(q) -> np.ndarray:
    """Flip signs so consecutive quaternions have non-negative dot products.

    The first quaternion keeps its sign; the rotations are unchanged.
    """
    q = np.array(q, dtype=float, copy=True, order="C")
    _make_continuous_in_place(q)
    return q


def _make_continuous_in_place(q: np.ndarray) -> None:
    """:func:`make_continuous` of an (n, 4) array, in place."""
    if len(q) < 2:
        return
    flips = np.concatenate(([False], np.cumsum(_dot(q[1:], q[:-1]) < 0) % 2 == 1))
    if flips.any():
        q[flips] = 0.0 - q[flips]  # no negative zeros in the output


def normalize(q, *, always: bool = False) -> np.ndarray:
    """Divide quaternions by their norms.

    Rows whose norm is within ``1e-15`` of 1 are returned bit for bit
    unchanged (so normalising is idempotent) unless ``always`` is set.
    """
    q = np.asarray(q, dtype=float)
    norms = np.sqrt(_dot(q, q))
    if not always:
        norms = np.where(np.abs(norms - 1.0) <= 1e-15, 1.0, norms)
    return q / norms[..., None]


def check_unit(q, source: str = "orientation", *, normalise: bool = False,
               row_source=None) -> np.ndarray:
    """Validate quaternions of shape ``(n, 4)``; return them unit and continuous.

    Parameters
    ----------
    q : array-like, shape (n, 4)
    source : str
        Names the input in error messages.
    normalise : bool
        Accept quaternions of any non-zero norm and normalise them; otherwise
        a norm off 1 by more than :data:`UNIT_TOLERANCE` is an error.
    row_source : callable, optional
        ``row_source(i)`` names the file line of sample ``i`` (``"file:12"``);
        by default errors name ``"source: sample i"``.

    Raises
    ------
    InputError
        Wrong shape, non-finite values, a zero quaternion or (without
        ``normalise``) one that is not unit.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise InputError(f"{source}: expected quaternions with shape (n, 4), got {q.shape}")

    def where(i: int) -> str:
        return f"{source}: sample {i}" if row_source is None else row_source(i)

    bad = np.flatnonzero(~np.all(np.isfinite(q), axis=1))
    if bad.size:
        raise InputError(f"{where(int(bad[0]))}: non-finite quaternion value")
    norms = np.sqrt(np.einsum("ij,ij->i", q, q))
    if normalise:
        bad = np.flatnonzero(norms < 1e-12)
        if bad.size:
            raise InputError(f"{where(int(bad[0]))}: quaternion of norm {norms[bad[0]]:.3g} "
                             "has no direction")
    else:
        bad = np.flatnonzero(np.abs(norms - 1.0) > UNIT_TOLERANCE)
        if bad.size:
            i = int(bad[0])
            raise InputError(f"{where(i)}: quaternion has norm {norms[i]:.9g}, expected 1 "
                             f"within {UNIT_TOLERANCE:g} (use --normalize to accept it)")
    return make_continuous(normalize(q))


# ------------------------------------------------------------ the edit


def spread_corrections(param, indices, corrections) -> np.ndarray:
    """Interpolate world-frame corrections along the path by SLERP.

    Parameters
    ----------
    param : array-like, shape (n,)
        Non-decreasing path parameter (sample index, or arc length).
        Where two consecutive constrained samples have the same parameter,
        the sample index is used on that stretch.
    indices : array-like of int, shape (k,)
        Sorted unique constrained samples, k >= 1.
    corrections : array-like, shape (k, 4)
        Unit quaternion correction at each constrained sample.

    Returns
    -------
    ndarray, shape (n, 4)
        ``D_i``: constant before the first and after the last constrained
        sample, on the shortest geodesic between consecutive ones, spaced in
        proportion to ``param``.
    """
    return _stacked(np.stack(_spread(param, indices, corrections)))


def _mul(a, b, conj_a: bool = False):
    """Hamilton product ``a * b`` (or ``conj(a) * b``) of component tuples."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    if conj_a:  # grouped so that conj(q) * q has an exactly zero vector part
        return ((aw * bx - ax * bw) - (ay * bz - az * by),
                (aw * by - ay * bw) - (az * bx - ax * bz),
                (aw * bz - az * bw) - (ax * by - ay * bx),
                (aw * bw + ax * bx) + (ay * by + az * bz))
    return ((aw * bx + ax * bw) + (ay * bz - az * by),
            (aw * by + ay * bw) + (az * bx - ax * bz),
            (aw * bz + az * bw) + (ax * by - ay * bx),
            (aw * bw - ax * bx) - (ay * by + az * bz))


def _spread(param, indices, corrections):
    """:func:`spread_corrections` as a tuple of 4 component arrays of shape (n,)."""
    u = np.asarray(param, dtype=float)
    idx = np.asarray(indices, dtype=np.intp)
    c = make_continuous(normalize(corrections, always=True))
    n, k = len(u), len(idx)
    if k == 1:
        return tuple(np.full(n, v) for v in c[0])
    rel = log(multiply(conjugate(c[:-1]), c[1:]))  # (k - 1, 3)
    angle = np.sqrt(np.sum(rel**2, axis=1))
    axis = rel / np.where(angle > 0, angle, 1.0)[:, None]
    # c_j * exp(h u) = sin(h) (c_j * (u, 0)) + cos(h) c_j: per stretch two constant
    # quaternions, so each sample costs 2 products per component (exact for h = 0)
    turn = np.stack(_mul(tuple(c[:-1].T), (*axis.T, np.zeros(k - 1))), axis=1)
    if k == 2:  # one stretch: constants instead of gathers
        seg = None
        lo, hi = idx[0], idx[1]
        half_angle, a_part, b_part = 0.5 * angle[0], turn[0], c[0]
    else:
        seg = np.clip(np.searchsorted(idx, np.arange(n), side="right") - 1, 0, k - 2)
        lo, hi = idx[seg], idx[seg + 1]
        half_angle = 0.5 * angle[seg]
        a_part = tuple(turn[seg, j] for j in range(4))
        b_part = tuple(c[seg, j] for j in range(4))
    span = u[hi] - u[lo]
    if param is None or np.all(span > 0):
        tau = np.clip((u - u[lo]) / span, 0.0, 1.0)
    else:
        by_index = span <= 0
        num = np.where(by_index, np.arange(n) - lo, u - u[lo])
        tau = np.clip(num / np.where(by_index, hi - lo, span), 0.0, 1.0)
    half = half_angle * tau
    sin, cos = np.sin(half), np.cos(half)
    return tuple(sin * a_part[j] + cos * b_part[j] for j in range(4))


def edit_orientations(reference, indices, targets, param=None) -> np.ndarray:
    """Meet orientation constraints exactly, keeping neighbour relative rotations.

    Returns the global minimiser of the rotational objective in the module
    docstring (with ``param=None``), computed in closed form in O(n).

    Parameters
    ----------
    reference : array-like, shape (n, 4)
        Unit quaternions of the reference (scalar last).
    indices : array-like of int, shape (k,)
        Orientation-constrained samples (unique, ``0 <= i < n``). With k = 0
        the reference is returned.
    targets : array-like, shape (k, 4)
        Unit quaternion each constrained sample must take.
    param : array-like, shape (n,), optional
        Spread the correction in proportion to this parameter instead of the
        sample index (``shear`` uses arc length); the result is then no
        longer the minimiser of the objective.

    Returns
    -------
    ndarray, shape (n, 4)
        Unit, sign-continuous quaternions; equal to ``targets`` (up to sign)
        at the constrained samples, and bit for bit equal to ``reference``
        wherever the correction is the identity (in particular everywhere
        when every target equals its reference orientation).
    """
    q = normalize(reference)
    idx = np.asarray(indices, dtype=np.intp).ravel()
    t = np.asarray(targets, dtype=float).reshape(len(idx), 4)
    n = len(q)
    if idx.size == 0:
        return make_continuous(q)
    if idx.min() < 0 or idx.max() >= n or has_duplicates(idx):
        raise InputError(f"orientation constraint indices must be unique in 0..{n - 1}")
    order = np.argsort(idx)
    return _edit(q, idx[order], t[order], param)[0]


def _edit(q: np.ndarray, idx: np.ndarray, t, param=None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`edit_orientations` on checked input: unit ``q`` (n, 4), sorted unique
    ``idx`` (k >= 1). Also returns the corrections' angles between consecutive
    constrained samples, shape (k - 1,) (see :func:`correction_steps`)."""
    n = len(q)
    t = normalize(t)
    u = np.arange(n, dtype=float) if param is None else np.asarray(param, dtype=float)
    corrections = make_continuous(normalize(multiply(t, conjugate(q[idx])), always=True))
    result = np.empty((n, 4))
    # products of unit quaternions: unit to a few ulps, no normalisation needed
    for j, values in enumerate(_mul(_spread(u, idx, corrections), tuple(_components(q)))):
        result[:, j] = values
    result[idx] = t * np.where(_dot(t, result[idx]) < 0, -1.0, 1.0)[:, None]
    _make_continuous_in_place(result)
    if np.dot(result[0], q[0]) < 0:  # keep the reference's sign where nothing changed
        np.subtract(0.0, result, out=result)  # no negative zeros
    return result, angle_between(corrections[:-1], corrections[1:])


def correction_steps(param, indices, angles) -> tuple[float, float]:
    """Sum of squares and largest of the angles between consecutive corrections.

    By the conjugation identity of the module docstring, the angle of
    ``a_i^T a'_i`` equals that of ``D_i^T D_{i+1}``: on a stretch between
    constrained samples ``a < b`` whose corrections differ by ``theta``,
    each step turns by ``theta * (u_{i+1} - u_i) / (u_b - u_a)`` (by
    ``theta / (b - a)`` in the sample index), and by 0 outside the
    constrained samples. So the edit's shape deviation is known without
    measuring it: O(k) in the sample index, O(n) for a parameter.

    Parameters
    ----------
    param : array-like, shape (n,), or None
        The path parameter of :func:`spread_corrections` (None: the index).
    indices : array-like of int, shape (k,)
        Sorted constrained samples.
    angles : array-like, shape (k - 1,)
        Angles between consecutive corrections (rad).

    Returns
    -------
    sum_of_squares, largest : float
        The rotational objective of the edit and its largest step (rad).
    """
    idx = np.asarray(indices, dtype=np.intp)
    theta = np.asarray(angles, dtype=float)
    if len(idx) < 2:
        return 0.0, 0.0
    m = np.diff(idx)
    if param is None:
        return float(np.sum(theta**2 / m)), float(np.max(theta / m))
    u = np.asarray(param, dtype=float)
    span = u[idx[1:]] - u[idx[:-1]]
    seg = np.repeat(np.arange(len(m)), m)
    by_index = span <= 0
    fraction = np.diff(u[idx[0]:idx[-1] + 1]) / np.where(by_index, 1.0, span)[seg]
    steps = theta[seg] * np.where(by_index[seg], 1.0 / m[seg], fraction)
    return float(np.sum(steps**2)), float(np.max(steps))


def relative_rotations(q) -> np.ndarray:
    """``a_i = R_i^T R_{i+1}`` as quaternions, shape ``(n - 1, 4)``."""
    c = _components(q)
    return _stacked(np.stack(_mul(tuple(c[:, :-1]), tuple(c[:, 1:]), conj_a=True)))


def shape_deviation(reference, result) -> np.ndarray:
    """Angle of ``a_i^T a'_i`` for every neighbour pair, shape ``(n - 1,)`` (rad).

    Blind to a rotation of the whole trajectory (from either side).
    """
    r, p = _components(reference), _components(result)
    a = _mul(tuple(r[:, :-1]), tuple(r[:, 1:]), conj_a=True)
    b = _mul(tuple(p[:, :-1]), tuple(p[:, 1:]), conj_a=True)
    x, y, z, w = _mul(a, b, conj_a=True)
    return 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), np.abs(w))


def objective(reference, result) -> float:
    """The rotational objective ``sum_i ||log(a_i^T a'_i)||^2``."""
    return float(np.sum(shape_deviation(reference, result) ** 2))


def objective_gradient(reference, result) -> np.ndarray:
    """Gradient of :func:`objective` under world-frame perturbations.

    Returns ``g`` of shape ``(n, 3)`` with
    ``objective(R'_i -> exp(e_i) R'_i) = objective + g_i . e_i + O(|e|^2)``.
    With ``D_i = R'_i R_i^T`` the gradient is
    ``g_j = 2 (log(D_j D_{j-1}^T) - log(D_{j+1} D_j^T))`` (missing terms are
    zero at the ends); it vanishes at free samples of a stationary point.
    """
    q = np.asarray(reference, dtype=float)
    p = np.asarray(result, dtype=float)
    d = multiply(p, conjugate(q))
    step = log(multiply(d[1:], conjugate(d[:-1])))  # log(D_{i+1} D_i^T), (n - 1, 3)
    g = np.zeros((len(q), 3))
    g[1:] += 2.0 * step
    g[:-1] -= 2.0 * step
    return g


def average_rotation(corrections) -> np.ndarray:
    """The rotation ``Q`` maximising ``sum_j (q_j . Q)^2``, as a quaternion.

    For unit quaternions this is the chordal L2 mean: it minimises
    ``sum_j ||Q - C_j||_F^2`` over rotation matrices (sign-invariant).
    """
    c = np.asarray(corrections, dtype=float).reshape(-1, 4)
    _, vectors = np.linalg.eigh(c.T @ c)
    mean = vectors[:, -1]
    return mean if mean[3] >= 0 else -mean


def matrix_to_quaternion(rotation) -> np.ndarray | None:
    """Quaternion of a rotation of positions: 3x3 as is, 2x2 about the z axis.

    Returns None for other dimensions (the rotation cannot act on a 3-D
    orientation).
    """
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape == (2, 2):
        half = 0.5 * np.arctan2(rotation[1, 0], rotation[0, 0])
        return np.array([0.0, 0.0, np.sin(half), np.cos(half)])
    if rotation.shape == (3, 3):
        return _matrix_quaternion(rotation)
    return None


def _matrix_quaternion(m: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method).

    Takes the square root of the largest of ``1 + trace`` and ``1 + 2 m_ii -
    trace`` (at least 1, so accurate for every rotation, 180 degrees
    included); scipy's ``Rotation.from_matrix`` costs 0.1 ms a call.
    """
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    pivots = (trace, m[0, 0], m[1, 1], m[2, 2])
    k = int(np.argmax(pivots))
    q: tuple[float, ...]
    if k == 0:
        w = 0.5 * math.sqrt(1.0 + trace)
        f = 0.25 / w
        q = ((m[2, 1] - m[1, 2]) * f, (m[0, 2] - m[2, 0]) * f, (m[1, 0] - m[0, 1]) * f, w)
    else:
        i, j, h = k - 1, k % 3, (k + 1) % 3
        v = [0.0, 0.0, 0.0]
        v[i] = 0.5 * math.sqrt(max(1.0 + 2.0 * m[i, i] - trace, 0.0))
        f = 0.25 / v[i]
        v[j] = (m[j, i] + m[i, j]) * f
        v[h] = (m[h, i] + m[i, h]) * f
        q = (*v, (m[h, j] - m[j, h]) * f)
    out = np.array(q, dtype=float)
    return out / math.sqrt(float(out @ out))


# ------------------------------------------------------------ pipeline state


@dataclasses.dataclass(frozen=True)
class OrientationState:
    """The orientation part of an edit, carried by ``EditState.orientation``.

    Attributes
    ----------
    current : ndarray, shape (n, 4)
        The orientations so far (unit quaternions, scalar last).
    reference : ndarray, shape (n, 4)
        The reference the orientation edit keeps the relative rotations of:
        the input, rotated by ``align`` once it has run.
    original : ndarray, shape (n, 4)
        The input orientations, never changed.
    indices : ndarray of int, shape (k,)
        Orientation-constrained samples, sorted and unique.
    targets : ndarray, shape (k, 4)
        The orientation each of them must take.
    """

    current: np.ndarray
    reference: np.ndarray
    original: np.ndarray
    indices: np.ndarray
    targets: np.ndarray

    @classmethod
    def start(cls, orientation, indices=(), targets=()) -> OrientationState:
        """The state of an input orientation path and its constraints."""
        q = np.asarray(orientation, dtype=float)
        idx = np.asarray(indices, dtype=np.intp).ravel()
        t = np.asarray(targets, dtype=float).reshape(len(idx), 4)
        order = np.argsort(idx, kind="stable")
        return cls(q, q, q, idx[order], t[order])

    def replace(self, **changes) -> OrientationState:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)


def align_state(state: OrientationState, rotation=None) -> tuple[OrientationState, float]:
    """Rotate every orientation (reference and current) from the left.

    ``rotation`` is the similarity rotation of the positions (2x2: about z,
    3x3); other dimensions leave the orientations as they are. Without a
    rotation and with orientation constraints, the rotation ``Q`` minimising
    ``sum_c ||Q R_c - T_c||_F^2`` is used (orientations aligned alone).
    Returns the new state and the rotation angle (rad).
    """
    if rotation is not None:
        q = matrix_to_quaternion(rotation)
    elif len(state.indices):
        q = average_rotation(multiply(state.targets, conjugate(state.reference[state.indices])))
    else:
        q = None
    if q is None:
        return state, 0.0
    if np.array_equal(q, IDENTITY):
        return state, 0.0
    angle = float(angle_between(IDENTITY, q))
    reference = _turned(q, state.reference)
    _make_continuous_in_place(reference)
    return state.replace(reference=reference, current=reference), angle


def _turned(rotation, q) -> np.ndarray:
    """``rotation * q_i`` for every row of ``q`` (n, 4), as a new C-ordered array.

    One quaternion multiplying from the left is a 4x4 matrix: one pass over
    ``q`` (numpy's einsum loop: no BLAS threads, about twice as fast as
    :func:`multiply` at n = 1e6).
    """
    ax, ay, az, aw = (float(v) for v in rotation)
    left = np.array([[aw, -az, ay, ax], [az, aw, -ax, ay], [-ay, ax, aw, az],
                     [-ax, -ay, -az, aw]])
    return np.einsum("ij,kj->ik", np.asarray(q, dtype=float), left)


def state_figures(state: OrientationState, current=None) -> dict:
    """Report figures of an orientation edit (radians).

    ``orientation_constraint_error``: largest angle between a constrained
    sample and its target; ``orientation_shape_deviation_rms`` / ``_max``:
    the angle of ``a_i^T a'_i`` against the (aligned) reference;
    ``orientation_objective``: the rotational objective.
    """
    current = state.current if current is None else current
    dev = shape_deviation(state.reference, current)
    figures = {
        "orientation_constraints": int(len(state.indices)),
        "orientation_shape_deviation_rms": float(np.sqrt(np.mean(dev**2))),
        "orientation_shape_deviation_max": float(dev.max()),
        "orientation_objective": float(np.sum(dev**2)),
    }
    if len(state.indices):
        gap = angle_between(current[state.indices], state.targets)
        figures["orientation_constraint_error"] = float(gap.max())
    return figures


def edit_stage_state(edit_state, param=None):
    """The orientation step of ``laplace`` (``param=None``) and ``shear`` (arc length).

    Takes and returns an :class:`~laptraj.stages.base.EditState`; a state
    without orientations is returned as it is.
    """
    o = edit_state.orientation
    if o is None:
        return edit_state
    if len(o.indices) == 0:
        current = make_continuous(o.reference)
        figures = state_figures(o, current)
    else:
        # the reference is unit (checked when read, turned by align) and the
        # constraints sorted and unique (resolved): the figures follow from the
        # corrections (correction_steps) instead of a pass over the result
        current, angles = _edit(o.reference, o.indices, o.targets, param)
        total, largest = correction_steps(param, o.indices, angles)
        n = len(current)
        gap = angle_between(current[o.indices], o.targets)
        figures = {
            "orientation_constraints": int(len(o.indices)),
            "orientation_shape_deviation_rms": math.sqrt(total / max(n - 1, 1)),
            "orientation_shape_deviation_max": largest,
            "orientation_objective": total,
            "orientation_constraint_error": float(gap.max()),
        }
    figures = {**edit_state.figures, **figures}
    return edit_state.replace(orientation=o.replace(current=current), figures=figures)


#: The keys of :func:`orientation_metrics` (``laptraj metrics`` on pose trajectories).
ORIENTATION_METRIC_KEYS: dict[str, str] = {
    "orientation_constraints": "number of orientation-constrained samples",
    "orientation_constraint_error_max": "largest angle between a constrained sample's "
                                        "orientation and its target, radians",
    "orientation_shape_deviation_rms": "RMS over neighbour pairs of the angle of a_i^T a'_i "
                                       "(a_i = R_i^T R_{i+1}), radians",
    "orientation_shape_deviation_max": "largest angle of a_i^T a'_i, radians",
    "max_rotation": "largest angle between a sample's orientation and its reference, radians",
}


def orientation_metrics(reference, result, indices=(), targets=()) -> dict:
    """How far the orientations of ``result`` are from ``reference`` (radians).

    Parameters
    ----------
    reference, result : array-like, shape (n, 4)
        Unit quaternions (scalar last), the reference aligned as the edit did.
    indices : array-like of int, shape (k,)
    targets : array-like, shape (k, 4)

    Returns
    -------
    dict
        The keys of :data:`ORIENTATION_METRIC_KEYS` (None where not defined).
    """
    reference = np.asarray(reference, dtype=float)
    result = np.asarray(result, dtype=float)
    if reference.shape != result.shape or reference.ndim != 2 or reference.shape[1] != 4:
        raise InputError(f"the result has orientations of shape {result.shape}, the "
                         f"reference {reference.shape}")
    idx = np.asarray(indices, dtype=np.intp).ravel()
    dev = shape_deviation(reference, result)
    out: dict = dict.fromkeys(ORIENTATION_METRIC_KEYS)
    out["orientation_constraints"] = int(idx.size)
    if idx.size:
        t = np.asarray(targets, dtype=float).reshape(idx.size, 4)
        out["orientation_constraint_error_max"] = float(angle_between(result[idx], t).max())
    out["orientation_shape_deviation_rms"] = float(np.sqrt(np.mean(dev**2)))
    out["orientation_shape_deviation_max"] = float(dev.max())
    out["max_rotation"] = float(angle_between(reference, result).max())
    return out


def orientation_constraints(system) -> tuple[np.ndarray, np.ndarray]:
    """Sorted orientation-constrained samples ``(k,)`` and targets ``(k, 4)`` of a
    resolved constraint system (``System.extra["orientation"]``)."""
    entries = sorted(getattr(system, "extra", {}).get("orientation", ()), key=lambda e: e[0])
    indices = np.array([e[0] for e in entries], dtype=np.intp)
    targets = np.array([e[1] for e in entries], dtype=float).reshape(len(entries), 4)
    return indices, targets

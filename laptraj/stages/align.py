"""Least-squares similarity alignment (seed paper section IV-A, eqs 4-12).

Finds scale ``c``, rotation ``R`` and translation ``t`` minimising
``sum ||p_d - (c R p_s + t)||^2`` over the constrained samples (Umeyama's
SVD solution, with the reflection fix of eq 12), and applies it to the
whole trajectory.

Degenerate correspondence sets never produce NaN:

- one point, or all source (or all target) points coinciding: translation
  only (``c = 1``, ``R = I``);
- two points, or collinear points (any d >= 3), or in general points that
  span fewer than d - 1 directions: the rotation is undetermined off their
  span, and there the rotation closest to the identity is used (for a line,
  the smallest rotation that turns the source line onto the target line);
- ``scale=False`` / ``rotation=False`` fix ``c = 1`` / ``R = I``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj._records import record
from laptraj._validate import check_points, sample_indices
from laptraj.constraints.system import CANONICAL_KINDS
from laptraj.errors import ConstraintError, InputError
from laptraj.stages.base import EditState, Param, Stage

#: Singular values below this fraction of the largest count as zero.
RANK_TOLERANCE = 1e-12


@record(frozen=True)
class Similarity:
    """A similarity transform ``p -> scale * rotation @ p + translation``.

    Attributes
    ----------
    scale : float
    rotation : ndarray, shape (d, d)
        A proper rotation (determinant +1).
    translation : ndarray, shape (d,)
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points) -> np.ndarray:
        """Transform points of shape ``(n, d)``."""
        points = np.asarray(points, dtype=float)
        return self.scale * points @ self.rotation.T + self.translation

    @classmethod
    def identity(cls, d: int) -> Similarity:
        """The identity transform in ``d`` dimensions."""
        return cls(1.0, np.eye(d), np.zeros(d))

    @classmethod
    def from_figures(cls, figures: Mapping[str, Any], d: int) -> Similarity:
        """The transform an ``align`` stage report describes (identity if none ran)."""
        if "rotation" not in figures:
            return cls.identity(d)
        return cls(float(figures["scale"]), np.array(figures["rotation"], dtype=float),
                   np.array(figures["translation"], dtype=float))

    def figures(self) -> dict[str, Any]:
        """The transform as report figures.

        ``scale``; ``rotation_deg``: in 2-D the signed counter-clockwise
        angle, in higher dimensions the largest angle of
        ``rotation_angles_deg`` (the ``d // 2`` angles by which the rotation
        turns its invariant planes, largest first); ``rotation`` (the matrix)
        and ``translation``.
        """
        d = len(self.translation)
        angles = np.degrees(rotation_angles(self.rotation))
        if d == 2:
            signed = float(np.degrees(np.arctan2(self.rotation[1, 0], self.rotation[0, 0])))
        else:
            signed = float(angles[0]) if angles.size else 0.0
        return {
            "scale": self.scale,
            "rotation_deg": signed,
            "rotation_angles_deg": angles,
            "rotation": self.rotation,
            "translation": self.translation,
        }


def rotation_angles(rotation) -> np.ndarray:
    """The angles (radians, largest first) by which a rotation turns its planes.

    A proper rotation of ``R^d`` turns ``d // 2`` mutually orthogonal planes
    by angles in ``[0, pi]``; its eigenvalues are ``exp(+-i angle)`` (and 1 in
    odd dimensions). Rotations are normal matrices, so the eigenvalues are
    accurate to rounding.

    Parameters
    ----------
    rotation : array-like, shape (d, d)

    Returns
    -------
    ndarray, shape (d // 2,)
    """
    rotation = np.asarray(rotation, dtype=float)
    angles = np.sort(np.abs(np.angle(np.linalg.eigvals(rotation))))[::-1]
    return angles[0::2][: len(rotation) // 2].copy()


def similarity_from_correspondences(
    sources, targets, *, scale: bool = True, rotation: bool = True
) -> Similarity:
    """Least-squares similarity mapping ``sources`` onto ``targets`` (eqs 5-12).

    Parameters
    ----------
    sources, targets : array-like, shape (k, d)
        Corresponding points, k >= 1.
    scale : bool
        Estimate the scale factor (eq 10); otherwise ``c = 1``.
    rotation : bool
        Estimate the rotation (eq 9); otherwise ``R = I``.

    Returns
    -------
    Similarity
    """
    src = np.asarray(sources, dtype=float)
    dst = np.asarray(targets, dtype=float)
    if src.ndim != 2 or src.shape != dst.shape or len(src) == 0:
        raise InputError(
            f"Expected sources and targets with the same shape (k, d), k >= 1, "
            f"got {src.shape} and {dst.shape}"
        )
    k, d = src.shape
    # The finiteness of the points follows from that of the variances (any
    # non-finite value makes them NaN or inf), checked below: no pass of its own.
    with np.errstate(over="ignore", invalid="ignore"):
        mean_s, mean_d = np.add.reduce(src) / k, np.add.reduce(dst) / k  # eq 5
        cs, cd = src - mean_s, dst - mean_d  # eq 6
        var_s = float(np.einsum("ij,ij->", cs, cs)) / k  # eq 8
        var_d = float(np.einsum("ij,ij->", cd, cd)) / k
    if not (math.isfinite(var_s) and math.isfinite(var_d)):
        if not (np.isfinite(src).all() and np.isfinite(dst).all()):
            raise InputError("alignment points and targets must be finite")
        raise InputError(_overflow(src, dst))
    # Spreads below RANK_TOLERANCE of the largest coordinate count as a single point
    # (compared as standard deviations: the squared bound overflows for huge spans).
    bound = RANK_TOLERANCE * max(float(np.abs(src).max()), float(np.abs(dst).max()), 1.0)
    if math.sqrt(var_s) <= bound or math.sqrt(var_d) <= bound:
        return Similarity(1.0, np.eye(d), mean_d - mean_s)
    # Q maps source directions to target directions: Q = U S V^T (eq 7 transposed
    # so that R = U S' V^T acts on column vectors p_s).
    Q = cd.T @ cs / k
    if rotation:
        R, trace = _rotation_from_covariance(Q)
    else:
        R, trace = np.eye(d), float(np.trace(Q))
    c = trace / var_s if scale else 1.0  # eq 10
    if not math.isfinite(c) or c <= 0:
        c = 1.0
    translation = mean_d - c * R @ mean_s  # eq 11
    if not (np.isfinite(R).all() and np.isfinite(translation).all()):
        raise InputError(_overflow(src, dst))
    return Similarity(float(c), R, translation)


def _overflow(src: np.ndarray, dst: np.ndarray) -> str:
    largest = max(float(np.abs(src).max()), float(np.abs(dst).max()))
    return (f"the alignment overflowed: constrained samples or targets as large as "
            f"{largest:.3g}; the alignment accepts coordinates within +-1e+100 (squared "
            "distances overflow beyond): rescale the units")


def _rotation_from_covariance(Q: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation maximising ``tr(R^T Q)``, and that maximum (eqs 9 and 12).

    When the correspondences span fewer than ``d - 1`` directions (collinear
    points in 3-D, a plane in 4-D, ...), the rotation is only determined on
    their span; on the rest of the space the rotation closest to the
    identity is used, so directions the constraints say nothing about are
    turned as little as possible.
    """
    d = Q.shape[0]
    U, sv, Vt = np.linalg.svd(Q)
    rank = int(np.count_nonzero(sv > sv[0] * RANK_TOLERANCE)) if sv[0] > 0 else 0
    if rank >= d - 1:
        R = U @ Vt
        if np.linalg.det(R) < 0:  # eq 12: det(U) det(V) = -1
            U[:, -1] *= -1.0
            sv[-1] *= -1.0
            R = U @ Vt
        return R, float(sv.sum())
    V = Vt.T
    Ur, Uc, Vr, Vc = U[:, :rank], U[:, rank:], V[:, :rank], V[:, rank:]
    # W: the orthogonal map between the complements closest to the identity,
    # with the determinant that makes R a proper rotation.
    A, _, Bt = np.linalg.svd(Uc.T @ Vc)
    fix = np.ones(d - rank)
    if np.linalg.det(U) * np.linalg.det(V) * np.linalg.det(A) * np.linalg.det(Bt) < 0:
        fix[-1] = -1.0
    W = (A * fix) @ Bt
    return Ur @ Vr.T + Uc @ W @ Vc.T, float(sv[:rank].sum())


def minimal_rotation(u, v) -> np.ndarray:
    """The rotation by the smallest angle that turns direction ``u`` onto ``v``.

    It acts only in the plane spanned by ``u`` and ``v``, as the product of
    two reflections (exactly orthogonal even for nearly opposite
    directions). For exactly opposite directions, a half turn in a plane
    containing ``u`` is returned.

    Parameters
    ----------
    u, v : array-like, shape (d,)
        Non-zero vectors.

    Returns
    -------
    ndarray, shape (d, d)
    """
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    u = u / np.linalg.norm(u)
    v = v / np.linalg.norm(v)
    d = len(u)
    m = u + v
    norm = np.linalg.norm(m)
    if norm > 1e-300:
        m /= norm
        return (np.eye(d) - 2.0 * np.outer(m, m)) @ (np.eye(d) - 2.0 * np.outer(u, u))
    # Opposite directions: rotate by pi in the plane of u and the axis least aligned with it.
    e = np.zeros(d)
    e[int(np.argmin(np.abs(u)))] = 1.0
    w = e - np.dot(e, u) * u
    w /= np.linalg.norm(w)
    return np.eye(d) - 2.0 * np.outer(u, u) - 2.0 * np.outer(w, w)


def align(points, indices, targets, *, scale: bool = True, rotation: bool = True):
    """Align a trajectory so that chosen samples best match their targets.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The reference trajectory.
    indices : array-like of int, shape (k,)
        Samples that drive the alignment, k >= 1.
    targets : array-like, shape (k, d)
        Where those samples should go.
    scale, rotation : bool
        Allow a scale factor / a rotation (default both).

    Returns
    -------
    aligned_points : ndarray, shape (n, d)
    transform : Similarity
    """
    points = check_points(points, min_samples=1)
    indices = np.asarray(indices).ravel()
    if indices.size == 0:
        raise ConstraintError("align needs at least one constrained sample, got none")
    indices = sample_indices(indices, len(points), "alignment")
    transform = similarity_from_correspondences(
        points[indices], targets, scale=scale, rotation=rotation
    )
    return transform.apply(points), transform


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    if state.system is not None and "hold" in state.system.kinds:
        # A similarity would move the executed samples, which stay as recorded.
        return state.replace(figures={"skipped": "hold: the executed samples stay as recorded"})
    if state.system is not None and state.system.balls:
        # Equality targets and the centres of tolerance balls.
        indices, targets, _ = state.system.align_targets()
    else:
        indices, targets = state.indices[state.align_mask], state.targets[state.align_mask]
    if not len(indices):
        if state.orientation is not None and len(state.orientation.indices) and \
                params["rotation"]:
            return _align_orientations(state, None, {"constraints": 0})
        return state.replace(figures={"constraints": 0})
    aligned, transform = align(
        state.reference,
        indices,
        targets,
        scale=params["scale"],
        rotation=params["rotation"],
    )
    misfit = np.linalg.norm(aligned[indices] - targets, axis=1)
    figures = {
        "constraints": len(indices),
        **transform.figures(),
        "fit_residual_rms": float(np.sqrt(np.mean(misfit**2))),
        "fit_residual_max": float(misfit.max()),
    }
    state = state.replace(points=aligned, reference=aligned)
    if state.orientation is not None:
        return _align_orientations(state, transform.rotation, figures)
    return state.replace(figures=figures)


def _align_orientations(state: EditState, rotation, figures) -> EditState:
    """Rotate a pose trajectory's orientations with its positions (or alone)."""
    from laptraj.orientation import align_state

    orientation, angle = align_state(state.orientation, rotation)
    figures = {**figures, "orientation_rotation": angle}
    return state.replace(orientation=orientation, figures=figures)


STAGE = Stage(
    name="align",
    run=_run,
    params=(
        Param("scale", bool, True, "estimate a scale factor (--no-scale: c = 1)",
              flag="--scale/--no-scale"),
        Param("rotation", bool, True, "estimate a rotation (--no-rotation: R = I)",
              flag="--rotation/--no-rotation"),
    ),
    help="Similarity alignment (scale, rotation, translation) of the reference by SVD; "
    "the orientations of a pose trajectory turn with it (with orientation constraints "
    "only, the orientations are aligned alone).",
    # Fits the equality targets and the centres of tolerance balls; the other
    # kinds do not move the reference.
    supports=CANONICAL_KINDS | {"orientation", "hold"},
    edits_orientation=True,
)

"""Laplacian trajectory editing (seed paper sections III and IV-B, eqs 1-3, 13-15).

The edited trajectory ``P'`` minimises ``||L P' - Delta||^2`` with
``Delta = L P`` the differential coordinates of the (aligned) reference ``P``,
subject to positional constraints that are either met exactly (hard) or
added as weighted rows ``omega * w_c * (p'_c - c)`` (soft, eq 14).

The solve works on the displacement ``D = P' - P``, which minimises
``||L D||^2`` and is small compared with the coordinates. With uniform weights
it uses the closed form of :mod:`laptraj.solvers.laplace` (the optimum is a
cubic in the sample index between constrained samples: a k-unknown knot
system, then O(n) evaluation, numpy only); with scale-dependent weights the
banded augmented solve of :mod:`laptraj.solvers.banded` (scipy's LAPACK).
:class:`laptraj.LaplaceSystem` sets a problem up once and solves it for many
targets.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj.constraints.system import CANONICAL_KINDS, GEOMETRIC_KINDS
from laptraj.errors import ConstraintError
from laptraj.solvers.banded import REFINE_FROM
from laptraj.solvers.laplace import (
    ENDS,
    FIGURE_ROWS,
    MIN_SEGMENT_FRACTION,
    WEIGHTS,
    LaplaceSystem,
    laplacian_coefficients,
)
from laptraj.stages.base import EditState, Param, Stage, check_problem

__all__ = [
    "ENDS",
    "MIN_SEGMENT_FRACTION",
    "REFINE_FROM",
    "WEIGHTS",
    "LaplaceSystem",
    "differential_coordinates",
    "laplace",
    "laplacian_coefficients",
    "laplacian_matrix",
]


def laplacian_matrix(points: np.ndarray, weights: str = "uniform"):
    """The path Laplacian ``L`` (eq 3) as a sparse ``(n, n)`` CSR matrix."""
    import scipy.sparse as sp

    a, b = laplacian_coefficients(points, weights)
    n = len(points)
    return sp.diags([-a[1:], np.ones(n), -b[:-1]], [-1, 0, 1], format="csr")


def differential_coordinates(points: np.ndarray, weights: str = "uniform") -> np.ndarray:
    """Differential coordinates ``Delta = L P`` (eq 2), shape ``(n, d)``."""
    points = np.asarray(points, dtype=float)
    a, b = laplacian_coefficients(points, weights)
    delta = points.copy()
    delta[1:] -= a[1:, None] * points[:-1]
    delta[:-1] -= b[:-1, None] * points[1:]
    return delta


def laplace(
    points,
    indices,
    targets,
    *,
    hard: bool = True,
    omega: float = 1.0,
    weights: str = "uniform",
    ends: str = "keep",
    constraint_weights=None,
) -> np.ndarray:
    """Move constrained samples to targets, keeping differential coordinates.

    Solves eq 14 in the least-squares sense: the rows ``L P' = Delta`` of the
    reference's differential coordinates, plus the positional constraints.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The (aligned) reference trajectory ``P``, n >= 2, any d >= 1.
    indices : array-like of int, shape (k,)
        Constrained sample indices (unique, ``0 <= i < n``), k >= 1.
    targets : array-like, shape (k, d)
        Target position of each constrained sample.
    hard : bool
        Meet the constraints exactly (default). ``False`` adds them as soft
        rows weighted by ``omega`` (eq 14).
    omega : float
        Weight of soft constraints relative to the Laplacian rows (> 0).
    weights : {"uniform", "scale"}
        Umbrella weights of eq 1: uniform ``1`` or scale-dependent ``1/l_ij``.
    ends : {"keep", "free"}
        Keep the two endpoint rows of eq 3 (default), or drop them as the
        paper author's demo code does; ``"free"`` needs k >= 2.
    constraint_weights : array-like, shape (k,), optional
        Per-constraint weights multiplying ``omega`` in soft mode.

    Returns
    -------
    ndarray, shape (n, d)
        The edited trajectory ``P'``. With hard constraints the constrained
        rows equal ``targets`` exactly.

    Raises
    ------
    InputError
        Shapes that do not match, non-finite values, bad options.
    ConstraintError
        No constraint, an index out of range, duplicate indices, or too few
        constraints to fix the solution.
    """
    # The values of ``points`` are checked by the solve (see LaplaceSystem).
    points, indices, targets = check_problem(points, indices, targets, "laplace", finite=False)
    system = LaplaceSystem(points, indices, hard=hard, omega=omega, weights=weights, ends=ends,
                           constraint_weights=constraint_weights, response=False,
                           _checked="shape")
    return system.solve(targets)


# ---------------------------------------------------------------- the stage


def _check_soft_weights(state: EditState, params: Mapping[str, Any]) -> None:
    """Soft mode: omega times each constraint's weight must be representable (1e-100..1e100).

    Checked here, where the constraint is known, so the message names it.
    """
    if params["hard"] or len(state.indices) == 0:
        return
    weights = np.asarray(state.weights, dtype=float)
    penalties = params["omega"] * weights
    bad = np.flatnonzero(~((penalties >= 1e-100) & (penalties <= 1e100)))
    if bad.size:
        k = int(bad[0])
        raise ConstraintError(
            f"the constraint on sample {int(state.indices[k])}: its weight {weights[k]:g} "
            f"times omega {params['omega']:g} is {penalties[k]:g}; soft weights must lie "
            "between 1e-100 and 1e100")


def edit_stage_state(state: EditState) -> EditState:
    """The orientation step (:func:`laptraj.orientation.edit_stage_state`), loaded only for
    a pose trajectory."""
    if state.orientation is None:
        return state
    from laptraj.orientation import edit_stage_state as edit_orientations

    return edit_orientations(state)


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    _check_soft_weights(state, params)
    kinds = state.system.kinds if state.system is not None else frozenset()
    if "hold" in kinds:
        _check_hold(state, params)
    if "direction" in kinds and params["hard"]:
        _check_held_directions(state)
    # The stage's parameters are the solvers' keyword arguments.
    options = {name: params[name] for name in ("hard", "omega", "weights", "ends")}
    if kinds & GEOMETRIC_KINDS:
        from laptraj.solvers.constrained import laplace_constrained

        try:
            points, figures = laplace_constrained(state.reference, state.system, **options)
        except (OverflowError, FloatingPointError):
            raise ConstraintError(OVERFLOW) from None
        return edit_stage_state(state.replace(points=points, figures=figures))
    if len(state.indices) == 0:  # orientation constraints only: positions keep the reference
        return edit_stage_state(state.replace(points=state.reference))
    system = LaplaceSystem(state.reference, state.indices, **options,
                           constraint_weights=state.weights, refine_from=REFINE_FROM,
                           response=False)
    points = system.solve(state.targets)
    state = state.replace(points=points, figures=solve_figures(state, points, system))
    return edit_stage_state(state)


#: What a constrained solve whose numbers overflowed says (a region or an obstacle
#: near 1e300: the solver squares the problem's size).
OVERFLOW = ("the constrained Laplacian solve overflowed: a target, region, bound or "
            "obstacle lies too far out; the solve accepts coordinates within +-1e+100 "
            "(squared distances overflow beyond): rescale the units")


def _check_held_directions(state: EditState) -> None:
    """A direction between two exact targets is met by the targets or by nothing.

    Checked here, where the entry is known, so the message names it (the solver
    finds only that a row on held samples is violated). Loose (1e-6 rad), so a
    pair the solver accepts is never refused here.
    """
    system = state.system
    n = len(state.reference)
    exact = {int(i): k for k, i in enumerate(system.indices)}
    for dr in system.directions:
        i, j = dr.index, (dr.index + 1) % n
        if i not in exact or j not in exact:
            continue
        angle = dr.angle(system.targets[exact[j]] - system.targets[exact[i]])
        if angle > 1e-6:
            raise ConstraintError(
                f"{dr.where}: the exact targets of samples {i} and {j} leave sample {i} at "
                f"{angle:.3g} rad from its direction, and both are held; give one of them a "
                "tolerance or leave one out (or --soft)")


def _check_hold(state: EditState, params: Mapping[str, Any]) -> None:
    """A hold keeps its samples exactly: hard constraints, positions only."""
    where = state.system.extra["hold"].where
    if not params["hard"]:
        raise ConstraintError(f"{where}: a hold keeps the executed samples exactly and needs "
                              "hard constraints (leave out --soft / laplace.hard: false)")
    if state.orientation is not None:
        raise ConstraintError(f"{where}: a hold is not supported on a pose trajectory "
                              "(orientation columns)")


def largest_move(points: np.ndarray, reference: np.ndarray) -> float:
    """``max_i |points_i - reference_i|``, in blocks (no (n, d) temporary)."""
    rows = FIGURE_ROWS
    return max(float(np.linalg.norm(points[i:i + rows] - reference[i:i + rows], axis=1).max())
               for i in range(0, len(points), rows))


def solve_figures(state: EditState, points: np.ndarray, system: LaplaceSystem) -> dict:
    """The laplace stage's report figures, measured on its result.

    ``solver`` is the path taken (``closed form``, ``reduced + refinement``,
    ``banded`` or ``banded + refinement``) and ``unknowns`` the size of the system it solved;
    ``objective`` is eq 14's value, ``||L P' - Delta||^2`` over the kept rows
    plus, with soft constraints, ``sum (omega w_c)^2 ||p'_c - c||^2``;
    ``constraint_error`` the largest distance of a constrained sample from
    its target.
    """
    miss = np.linalg.norm(points[state.indices] - state.targets, axis=1)
    return {
        "solver": system.path,
        "constraints": "hard" if system.hard else "soft",
        "unknowns": system.unknowns,
        "refinement": system.path.endswith("+ refinement"),
        "objective": system.objective(points, state.targets),
        "constraint_error": float(miss.max()),
        "largest_move": largest_move(points, state.reference),
    }


STAGE = Stage(
    name="laplace",
    run=_run,
    params=(
        Param("hard", bool, True, "meet constraints exactly (--soft: weighted rows, eq 14)",
              flag="--hard/--soft"),
        Param("omega", float, 1.0, "weight of soft constraints (at most 1e100)", minimum=0,
              exclusive_minimum=True, maximum=1e100, flag="--omega",
              applies_when=("hard", (False,))),
        Param("weights", str, "uniform", "umbrella weights: uniform 1 or scale 1/l_ij",
              choices=WEIGHTS, flag="--weights"),
        Param("ends", str, "keep", "keep the endpoint rows of eq 3, or drop them (free)",
              choices=ENDS, flag="--ends"),
    ),
    help="Laplacian editing: keep differential coordinates, meet positional constraints; "
    "orientations keep their neighbour relative rotations and meet orientation "
    "constraints exactly.",
    edits_orientation=True,
    supports=CANONICAL_KINDS | {"orientation", "hold"},
)

"""The ``arap`` pipeline stage: relaxed ARAP post-processing (seed paper IV-C, eqs 17-23).

A thin adapter: moves the constrained samples onto their targets and calls
:func:`laptraj.solvers.arap.arap` with the stage's parameters. The solvers
live in :mod:`laptraj.solvers.arap`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj.stages.base import EditState, Param, Stage

#: The solvers of :func:`laptraj.solvers.arap.arap` (its ``METHODS``), named here so
#: that registering the stage does not import them: ``laptraj edit --stages
#: align,laplace`` never loads the ARAP solvers.
METHODS = ("relaxed", "relaxed-fast", "svd")

#: Constraint kinds beyond equality rows that method ``relaxed`` keeps (open paths and
#: loops).
INEQUALITY_KINDS = frozenset({"ball", "region", "direction", "bounds", "obstacle"})


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    from laptraj.solvers.arap import arap, arap_constrained

    start = np.array(state.points, dtype=float)
    start[state.indices] = state.targets
    kinds = state.system.kinds & INEQUALITY_KINDS if state.system is not None else frozenset()
    # The pipeline refuses these kinds for the other methods (_narrow).
    if kinds and params["method"] == "relaxed":
        points, report, extra = arap_constrained(
            start, state.reference, state.indices, state.system, mu=params["mu"],
            max_iterations=params["max_iterations"], tolerance=params["tolerance"])
        return state.replace(points=points,
                             figures={**report.figures(), "mu": params["mu"], **extra})
    points, report = arap(
        start,
        state.reference,
        state.indices,
        method=params["method"],
        mu=params["mu"],
        max_iterations=params["max_iterations"],
        tolerance=params["tolerance"],
        full_output=True,
        closed=state.system is not None and state.system.closed,
    )
    return state.replace(points=points, figures={**report.figures(), "mu": params["mu"]})


def _narrow(params: Mapping[str, Any]):
    """Methods other than ``relaxed`` keep equality constraints only."""
    if params["method"] == "relaxed":
        return None
    return (frozenset({"position", "orientation", "hold", "closed"}),
            f" with method {params['method']!r}")


STAGE = Stage(
    name="arap",
    run=_run,
    params=(
        Param("method", str, "relaxed",
              "relaxed (exact eq 21), relaxed-fast (the paper's approximation) or svd",
              choices=METHODS, flag="--arap"),
        Param("mu", float, 0.1, "weight of the length-ratio terms of eq 21", minimum=0,
              maximum=1e100, flag="--mu", applies_when=("method", ("relaxed", "relaxed-fast"))),
        Param("max_iterations", int, 100, "iteration limit (warns when reached), at most 100000",
              minimum=1, maximum=100_000, flag="--arap-iterations"),
        Param("tolerance", float, 1e-10, "relative cost decrease that counts as converged",
              minimum=0, flag=None),
    ),
    help="Relaxed ARAP (eqs 17-23): restore angles and length ratios of the reference; "
    "acts on positions (orientations stay as laplace made them).",
    # closed: the relaxed methods keep the loop's angles and ratios (every
    # sample has two neighbours); svd refuses it (arap()).
    supports=frozenset({"position", "orientation", "hold", "closed"}) | INEQUALITY_KINDS,
    narrow=_narrow,
)

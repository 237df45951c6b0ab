"""Replanning: set an edit up once, then solve it for new targets many times.

:class:`Editor` does everything that does not depend on the targets when it
is made: the checks, the pipeline's parameters, and the Laplacian system of
the constrained sample set (:class:`laptraj.solvers.laplace.LaplaceSystem`:
the closed form's response to each constraint, or a banded factorisation).
The Laplacian coefficients do not change under the similarity of ``align``
(eqs 4-12), so one system serves every aligned copy of the reference; a
solve is the alignment of ``k`` points, one ``(n, k) @ (k, d)`` product and,
with ``arap``, a relaxed ARAP descent warm-started from the previous result.

A hold (an executed prefix, :mod:`laptraj.constraints.kinds.hold`) keeps
samples ``0..k`` as recorded, and ``k + 1``, ``k + 2`` so that the
differential coordinates of ``k`` and ``k + 1`` are met exactly; ``align``
is then skipped, as in the pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from laptraj.constraints.kinds.hold import JUNCTION, last_executed
from laptraj.errors import ConstraintError, InputError, SolverError
from laptraj.pipeline import build_pipeline
from laptraj.solvers.laplace import LaplaceSystem
from laptraj.stages import DEFAULT_STAGES
from laptraj.stages.align import RANK_TOLERANCE, similarity_from_correspondences

#: The stages an Editor runs, in this order.
EDITOR_STAGES = ("align", "laplace", "arap")

#: A warm ARAP descent starts with the damping the last committed one ended
#: with, but not below this (relative to the Gauss-Newton diagonal): a few
#: ulps, below which ``lambda D`` is lost to rounding in ``A + lambda D``
#: and from which a run of accepted steps would drive it to 0, where a
#: rejected step could no longer raise it.
WARM_DAMPING_FLOOR = 1e-15


class Editor:
    """An edit of one reference trajectory, set up once and solved many times.

    Parameters
    ----------
    reference : array-like, shape (n, d)
        The recorded trajectory, n >= 3.
    indices : array-like of int, shape (k,)
        The constrained samples (negative values count from the end), in the
        order of the targets given to :meth:`solve`.
    stages : sequence of str
        A subsequence of ``("align", "laplace", "arap")`` that contains
        ``laplace``; default the pipeline's default ``align,laplace,arap``.
    params : mapping, optional
        ``{stage: {param: value}}``, as for :func:`laptraj.edit`.
    times : array-like, shape (n,), optional
        The time column (needed for ``hold_until_time``).
    hold_until : int, optional
        The last executed sample: samples ``0..hold_until`` stay as recorded
        (see the module docstring).
    hold_until_time : float, optional
        The same, given as a time: every sample at or before it is executed.
    executed : array-like, shape (m, d), optional
        What the robot executed, when it is not the reference (a plan of an
        earlier solve): the held samples (and the two junction samples) are
        kept where ``executed`` has them. Default: the reference.

    Examples
    --------
    >>> editor = Editor(points, [0, -1], stages=("align", "laplace"))
    >>> for goal in goals:                     # doctest: +SKIP
    ...     plan = editor.solve([start, goal])
    """

    def __init__(self, reference, indices, *, stages: Sequence[str] = DEFAULT_STAGES,
                 params: Mapping[str, Mapping[str, Any]] | None = None, times=None,
                 hold_until: int | None = None, hold_until_time: float | None = None,
                 executed=None):
        pipeline = build_pipeline(stages=list(stages), overrides=params)
        names = pipeline.names
        _check_stages(names)
        self.params = {stage.name: dict(p) for stage, p in pipeline.steps}
        self.stages = names
        self.reference = _check_reference(reference)
        n = len(self.reference)
        self.times = _check_times(times, n)
        self.indices = _check_indices(indices, n)
        self.hold = self._hold(hold_until, hold_until_time)
        self._pinned = (np.arange(min(self.hold + JUNCTION, n - 1) + 1)
                        if self.hold is not None else np.arange(0))
        clash = self.indices[self.indices < len(self._pinned)]
        if clash.size:
            raise ConstraintError(f"sample {int(clash.min())} is constrained but the hold keeps "
                                  "it as recorded (executed, or at the junction)")
        lp = self.params["laplace"]
        if self.hold is not None and not lp["hard"]:
            raise ConstraintError("a hold keeps the executed samples exactly and needs hard "
                                  "constraints (laplace hard: true)")
        self._all = np.concatenate([self.indices, self._pinned]).astype(np.intp)
        self._system = LaplaceSystem(self.reference, self._all, hard=lp["hard"],
                                     omega=lp["omega"], weights=lp["weights"], ends=lp["ends"])
        #: The warm start: (Laplacian solution, result) of the last committed solve.
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self._pending: tuple | None = None
        #: The last committed change of the Laplacian solution and of the ARAP correction.
        self._secant: tuple[np.ndarray, np.ndarray] | None = None
        self._descent: tuple | None = None  # the warm descents' free mask and normal equations
        #: The damping the last committed warm descent ended with (None: a cold start's).
        self._damping: float | None = None
        self._pinned_points = self._held_positions(executed)
        #: The (aligned) reference of the last committed solve.
        self.last_reference = self.reference
        self._response = self._system.response
        aligns = "align" in names and self.hold is None and len(self.indices)
        self._aligner = _Aligner(self.reference, self.indices, **self.params["align"]) \
            if aligns else None

    def _held_positions(self, executed) -> np.ndarray:
        if executed is None or not len(self._pinned):
            return self.reference[self._pinned]
        executed = np.asarray(executed, dtype=float)
        m = len(self._pinned)
        if executed.ndim != 2 or executed.shape[1] != self.reference.shape[1] or \
                len(executed) < m:
            raise InputError(f"`executed` must have shape (m, {self.reference.shape[1]}) with "
                             f"m >= {m} (the held samples and the junction), got shape "
                             f"{executed.shape}")
        held = np.array(executed[:m])
        if not np.all(np.isfinite(held)):
            raise InputError("`executed` contains non-finite values")
        return held

    def _hold(self, until, until_time) -> int | None:
        if until is not None and until_time is not None:
            raise InputError("give hold_until or hold_until_time, not both")
        n = len(self.reference)
        if until is not None:
            if isinstance(until, bool) or not isinstance(until, (int, np.integer)):
                raise InputError(f"`hold_until` must be a sample index, got {until!r}")
            return last_executed("index", int(until), None, n, "hold_until")
        if until_time is not None:
            return last_executed("time", float(until_time), self.times, n, "hold_until_time")
        return None

    def with_indices(self, indices) -> Editor:
        """A new Editor for another constrained sample set (a new factorisation)."""
        return Editor(self.reference, indices, stages=self.stages, params=self.params,
                      times=self.times, hold_until=self.hold, executed=self._pinned_points)

    def solve(self, targets, *, commit: bool = True) -> np.ndarray:
        """The edited trajectory (n, d) for ``targets`` (k, d), in the order of ``indices``.

        With ``arap``, the descent starts from the last committed solve's
        result moved by the change of the Laplacian solution (the constrained
        samples then sit on their new targets) and by the predicted change of
        the ARAP correction (:meth:`_predicted`), and from the Laplacian
        solution the first time, as :func:`laptraj.edit` does.

        With ``commit=False`` the result is not yet what later solves start
        from (nor :attr:`last_reference`): :meth:`commit` makes it so, once the
        plan has been delivered; a plan never committed leaves no trace.
        """
        d = self.reference.shape[1]
        targets = np.asarray(targets, dtype=float)
        if targets.shape != (len(self.indices), d):
            raise InputError(f"Expected targets with shape ({len(self.indices)}, {d}), "
                             f"got shape {targets.shape}")
        if not np.all(np.isfinite(targets)):
            raise InputError("targets contain non-finite values")
        aligned = self._aligned(targets)
        every = np.concatenate([targets, self._pinned_points])
        result = self._add_displacement(aligned, every - aligned[self._all])
        if self.params["laplace"]["hard"]:
            result[self._all] = every
        if not np.all(np.isfinite(result)):
            raise SolverError("the Laplacian solve produced non-finite values")
        laplace = result
        damping = None
        if "arap" in self.stages:
            result, damping = self._arap(result, aligned, every)
        self._pending = (aligned, laplace, result, damping)
        if commit:
            self.commit()
        return result

    def commit(self) -> None:
        """Take the last solve's result as the one later solves warm-start from."""
        if self._pending is not None:
            aligned, laplace, result, self._damping = self._pending
            self.last_reference = aligned
            if self._previous is not None and "arap" in self.stages:
                before, after = self._previous
                self._secant = (laplace - before, (result - laplace) - (after - before))
            self._previous = (laplace, result)
            self._pending = None

    def _add_displacement(self, aligned: np.ndarray, shifts: np.ndarray) -> np.ndarray:
        """``aligned + D(shifts)``: one ``(n, k) @ (k, d)`` product when the closed
        form's response is precomputed."""
        response = self._response
        if response is None:
            return aligned + self._system.displacement(shifts)
        out = response @ shifts[self._system.order]
        out += aligned
        return out

    def _aligned(self, targets: np.ndarray) -> np.ndarray:
        if self._aligner is None:
            return self.reference
        return self._aligner.apply(targets)

    def _arap(self, laplace: np.ndarray, aligned: np.ndarray,
              every: np.ndarray) -> tuple[np.ndarray, float | None]:
        from laptraj.solvers.arap import arap

        if self._previous is None:
            start = laplace.copy()
        else:
            before, after = self._previous
            change = laplace - before
            start = after + change
            start += self._predicted(change)
        start[self._all] = every
        p = self.params["arap"]
        if self._previous is not None and p["method"] == "relaxed" and aligned.shape[1] == 2:
            return self._descend(start, aligned, p)
        result = arap(start, aligned, self._all, method=p["method"], mu=p["mu"],
                      max_iterations=p["max_iterations"], tolerance=p["tolerance"])
        return result, None

    def _predicted(self, change: np.ndarray) -> np.ndarray:
        """How much the ARAP correction (plan minus Laplacian solution) should change.

        A secant predictor: the correction's change over the last two
        committed solves, scaled by how far the Laplacian solution now moves
        along its change then (``<change, last> / <last, last>``, clipped to
        [0, 2]): a goal moving on steadily continues the correction's trend,
        a jump elsewhere leaves it as it was.
        """
        if self._secant is None:
            return np.zeros_like(change)
        last, corrected = self._secant
        norm = float(np.vdot(last, last))
        if not norm > 0:
            return np.zeros_like(change)
        along = min(max(float(np.vdot(change, last)) / norm, 0.0), 2.0)
        return along * corrected

    def _descend(self, start: np.ndarray, aligned: np.ndarray, p: Mapping[str, Any]):
        """One Levenberg-Marquardt descent on eq 21 from the warm start; ``(result,
        the damping it ended with)``.

        A cold 2-D solve also descends from the mirror-free signed-angle
        objective and keeps the better minimum; from a warm start the
        previous solve has already chosen, so one descent suffices. It starts
        with the damping the last warm descent ended with (a cold start's
        ``1e-9`` holds back the smooth modes of a long stretch, whose
        curvature is about ``stretch^-4`` of the diagonal, for a few extra
        iterations per solve), at least ``WARM_DAMPING_FLOOR`` and at most the
        cold start's.
        """
        import warnings

        from laptraj.errors import ConvergenceWarning
        from laptraj.solvers.arap.lm import _descend
        from laptraj.solvers.arap.normal import _DAMPING0
        from laptraj.solvers.arap.objective import _reference_terms
        from laptraj.solvers.blas_threads import one_blas_thread

        if self._descent is None:
            from laptraj.solvers.arap.normal import _NormalEquations

            free = np.ones(len(start), dtype=bool)
            free[self._all] = False
            n, d = start.shape
            self._descent = (free, _NormalEquations(n, d, free))
        free, system = self._descent
        damping = None if self._damping is None else min(max(self._damping, WARM_DAMPING_FLOOR),
                                                         _DAMPING0)
        with one_blas_thread():  # the banded solves' tiny BLAS calls (see blas_threads)
            result, report = _descend(start, aligned, _reference_terms(aligned), free,
                                      math.sqrt(p["mu"]), p["max_iterations"],
                                      p["tolerance"], system=system, damping=damping)
        if not report.converged:
            warnings.warn(f"arap (relaxed) did not converge in {p['max_iterations']} "
                          "iterations; returning the best iterate", ConvergenceWarning,
                          stacklevel=3)
        return result, report.damping


class _Aligner:
    """``align`` for one reference and sample set: the source side precomputed.

    The same arithmetic as :func:`laptraj.stages.align.similarity_from_correspondences`
    (eqs 5-12); in 2-D the rotation maximising ``tr(R^T Q)`` is the angle
    ``atan2(Q10 - Q01, Q00 + Q11)``, with maximum the hypotenuse of the two,
    which spares an SVD per solve.
    """

    def __init__(self, reference: np.ndarray, indices: np.ndarray, scale: bool,
                 rotation: bool) -> None:
        self.reference, self.scale, self.rotation = reference, scale, rotation
        self.sources = reference[indices]
        self.k, self.d = self.sources.shape
        self.mean_s = self.sources.mean(axis=0)
        self.cs = self.sources - self.mean_s
        self.var_s = np.einsum("ij,ij->", self.cs, self.cs) / self.k
        self.cs_flat = self.cs.ravel()
        self.span_s = max(np.abs(self.sources).max(), 1.0)

    def apply(self, targets: np.ndarray) -> np.ndarray:
        if self.d != 2 or not self.rotation:
            t = similarity_from_correspondences(self.sources, targets, scale=self.scale,
                                                rotation=self.rotation)
            return t.apply(self.reference)
        k = self.k
        mean_d = np.add.reduce(targets, axis=0) / k  # ndarray.mean costs more than the sum
        cd = targets - mean_d
        flat = cd.ravel()
        var_d = float(flat @ flat) / k
        span = max(self.span_s, float(np.abs(targets).max()))
        floor = np.float64(RANK_TOLERANCE * span) ** 2  # inf, never OverflowError
        if self.var_s <= floor or var_d <= floor or not (np.isfinite(var_d) and
                                                          np.isfinite(floor)):
            t = similarity_from_correspondences(self.sources, targets, scale=self.scale,
                                                rotation=self.rotation)
            return t.apply(self.reference)
        cs = self.cs
        # Q = cd^T cs / k; only Q00 + Q11 and Q10 - Q01 matter in 2-D.
        cos_part = float(flat @ self.cs_flat) / k
        sin_part = float(cd[:, 1] @ cs[:, 0] - cd[:, 0] @ cs[:, 1]) / k
        trace = math.hypot(cos_part, sin_part)
        angle = math.atan2(sin_part, cos_part)
        c = trace / self.var_s if self.scale else 1.0
        if not math.isfinite(c) or c <= 0:
            c = 1.0
        co, si = c * math.cos(angle), c * math.sin(angle)
        linear = np.array([[co, si], [-si, co]])  # (c R)^T
        out = self.reference @ linear
        out += mean_d - self.mean_s @ linear
        return out


def _check_stages(names: Sequence[str]) -> None:
    unknown = [s for s in names if s not in EDITOR_STAGES]
    if unknown:
        raise InputError(f"an Editor runs the stages {', '.join(EDITOR_STAGES)}; got "
                         f"{unknown[0]!r} (retime a plan with laptraj.retime)")
    if "laplace" not in names:
        raise InputError("an Editor needs the laplace stage")
    if list(names) != [s for s in EDITOR_STAGES if s in names]:
        raise InputError(f"an Editor runs its stages in the order {', '.join(EDITOR_STAGES)}")


def _check_reference(reference) -> np.ndarray:
    points = np.array(reference, dtype=float)
    if points.ndim != 2 or len(points) < 3:
        raise InputError(f"Expected a reference with shape (n, d), n >= 3, "
                         f"got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError("the reference contains non-finite values")
    points.flags.writeable = False
    return points


def _check_times(times, n: int) -> np.ndarray | None:
    if times is None:
        return None
    t = np.array(times, dtype=float).ravel()
    if t.shape != (n,) or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError(f"`times` must be {n} finite, strictly increasing values")
    return t


def _check_indices(indices, n: int) -> np.ndarray:
    from laptraj._validate import has_duplicates, sample_indices

    idx = sample_indices(indices, n, "constraint")
    if has_duplicates(idx):
        raise ConstraintError("constraint indices must be unique")
    return idx

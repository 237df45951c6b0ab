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

import dataclasses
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

_TINY = float(np.finfo(float).tiny)

#: The stages an Editor runs, in this order.
EDITOR_STAGES = ("align", "laplace", "arap")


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
        #: The last committed descent's last factorization (a copy), for chord steps.
        self._factor: tuple | None = None
        self._pinned_points = self._held_positions(executed)
        #: The last committed solve's alignment, ``linear`` (d, d) on top of ``offset``
        #: (:meth:`_Aligner.transform`; None: the reference as it is).
        self._similarity: np.ndarray | None = None
        self._response = self._system.response
        aligns = "align" in names and self.hold is None and len(self.indices)
        self._aligner = _Aligner(self.reference, self.indices, **self.params["align"]) \
            if aligns else None
        self._affine = self._affine_map() if self._response is not None else None
        d = self.reference.shape[1]
        self._identity = np.vstack([np.eye(d), np.zeros((1, d))])  # no alignment

    def _affine_map(self) -> np.ndarray:
        """``M`` (n, d + 1 + K) with ``plan = M @ [linear; offset; targets]``.

        With the closed form's response ``R`` (n, K) to the constrained
        samples, the aligned reference ``A = P C + 1 c^T`` (``C = (s Q)^T``,
        ``c`` the offset; the reference ``P`` itself without align) and the
        targets ``T`` (K, d), the plan ``A + R (T - A[idx])`` is
        ``(P - R P[idx]) C + (1 - R 1) c^T + R T``: affine in the targets
        for a fixed similarity, and a solve one ``(n, d + 1 + K) @ (d + 1 +
        K, d)`` product. ``1 - R 1`` is 0 up to rounding (the Laplacian
        keeps a constant shift), kept for exactness to the stages'
        arithmetic.
        """
        response = np.empty_like(self._response)
        response[:, self._system.order] = self._response
        reference = np.asarray(self.reference)
        base = reference - response @ reference[self._all]
        constant = 1.0 - response.sum(axis=1)
        return np.ascontiguousarray(np.column_stack([base, constant, response]))

    @property
    def last_reference(self) -> np.ndarray:
        """The (aligned) reference of the last committed solve."""
        return self._aligned_reference(self._similarity)

    def _aligned_reference(self, similarity: np.ndarray | None) -> np.ndarray:
        """The reference moved by ``similarity`` (:meth:`_Aligner.transform`; None: as it
        is)."""
        if similarity is None:
            return self.reference
        out = self.reference @ similarity[:-1]
        out += similarity[-1]
        return out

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
        if not math.isfinite(targets.sum()) and not np.all(np.isfinite(targets)):
            raise InputError("targets contain non-finite values")
        similarity = self._aligner.transform(targets) if self._aligner is not None else None
        every = np.concatenate([targets, self._pinned_points]) if len(self._pinned) \
            else targets
        if self._affine is not None:
            head = similarity if similarity is not None else self._identity
            result = self._affine @ np.concatenate([head, every])
        else:
            aligned = self._aligned_reference(similarity)
            result = self._add_displacement(aligned, every - aligned[self._all])
        if self.params["laplace"]["hard"]:
            result[self._all] = every
        if not math.isfinite(result.sum()) and not np.all(np.isfinite(result)):
            raise SolverError("the Laplacian solve produced non-finite values")
        laplace = result
        damping = factor = None
        if "arap" in self.stages:
            result, damping, factor = self._arap(result, similarity, every)
        self._pending = (similarity, laplace, result, damping, factor)
        if commit:
            self.commit()
        return result


    def commit(self) -> None:
        """Take the last solve's result as the one later solves warm-start from."""
        if self._pending is not None:
            self._similarity, laplace, result, self._damping, factor = self._pending
            if factor is not None:
                self._factor = factor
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

    def _arap(self, laplace: np.ndarray, similarity: np.ndarray | None,
              every: np.ndarray) -> tuple[np.ndarray, float | None, tuple | None]:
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
        if self._previous is not None and p["method"] == "relaxed" and start.shape[1] == 2:
            return self._descend(start, similarity, p)
        aligned = self._aligned_reference(similarity)
        result = arap(start, aligned, self._all, method=p["method"], mu=p["mu"],
                      max_iterations=p["max_iterations"], tolerance=p["tolerance"])
        return result, None, None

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

    def _descend(self, start: np.ndarray, similarity: np.ndarray | None,
                 p: Mapping[str, Any]):
        """One Levenberg-Marquardt descent on eq 21 from the warm start; ``(result,
        the damping it ended with, a copy of its last factorization or None)``.

        A cold 2-D solve also descends from the mirror-free signed-angle
        objective and keeps the better minimum; from a warm start the
        previous solve has already chosen, so one descent suffices. It starts
        with the damping the last warm descent ended with (a cold start's
        ``1e-9`` holds back the smooth modes of a long stretch, whose
        curvature is about ``stretch^-4`` of the diagonal, for a few extra
        iterations per solve), within the bounds of
        :func:`laptraj.solvers.arap.normal.warm_damping`, and with chord steps
        from the last committed descent's last factorization while they make
        good progress (:func:`laptraj.solvers.arap.lm._levenberg_marquardt`:
        the matrix hardly changes when the goal moves a little, and a step
        then costs a back-substitution, not a new system and its
        factorization). The terms of eq 21
        (turning angles, length ratios, the turns' sides) are those of the
        reference for every alignment (a similarity without reflection): made
        once, with the degenerate length scaled by the alignment's.
        """
        import warnings

        from laptraj.errors import ConvergenceWarning
        from laptraj.solvers.arap.lm import _descend
        from laptraj.solvers.arap.normal import warm_damping
        from laptraj.solvers.arap.objective import _reference_terms
        from laptraj.solvers.blas_threads import one_blas_thread

        if self._descent is None:
            from laptraj.solvers.arap.normal import _NormalEquations

            free = np.ones(len(start), dtype=bool)
            free[self._all] = False
            n, d = start.shape
            self._descent = (free, _NormalEquations(n, d, free),
                             _reference_terms(np.asarray(self.reference)))
        free, system, terms = self._descent
        if similarity is not None:
            (a, b), (c, e) = similarity[:2].tolist()  # 2-D: c R^T, whose determinant is c^2
            scale = math.sqrt(abs(a * e - b * c))
            terms = dataclasses.replace(terms, tol=max(terms.tol * scale, _TINY))
        damping = warm_damping(self._damping)
        with one_blas_thread():  # the banded solves' tiny BLAS calls (see blas_threads)
            result, report = _descend(start, None, terms, free,
                                      math.sqrt(p["mu"]), p["max_iterations"],
                                      p["tolerance"], system=system, damping=damping,
                                      factor=self._factor, warm=True)
        if not report.converged:
            warnings.warn(f"arap (relaxed) did not converge in {p['max_iterations']} "
                          "iterations; returning the best iterate", ConvergenceWarning,
                          stacklevel=3)
        factor = None
        if report.factor is not None:
            matrix, value, weights = report.factor
            factor = (matrix.copy(order="F"), value, weights)
        return result, report.damping, factor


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
        self.cs_rows = self.cs.tolist()
        self.mean_s_pair = tuple(self.mean_s.tolist())
        self.span_s = max(float(np.abs(self.sources).max()), 1.0)

    def transform(self, targets: np.ndarray) -> np.ndarray:
        """The alignment to ``targets`` as one array ``(d + 1, d)``: ``linear`` on top
        of ``offset``; the aligned reference is ``reference @ linear + offset``.
        In 2-D the few sums over the k targets in Python floats (numpy's calls
        cost more than the arithmetic of a handful of points)."""
        if self.d != 2 or not self.rotation:
            return self._general(targets)
        k = self.k
        rows = targets.tolist()
        sx = sy = 0.0
        for x, y in rows:
            sx += x
            sy += y
        mx, my = sx / k, sy / k
        var = cos_part = sin_part = top = 0.0
        for (x, y), (px, py) in zip(rows, self.cs_rows, strict=True):
            dx, dy = x - mx, y - my
            var += dx * dx + dy * dy
            cos_part += dx * px + dy * py  # Q = cd^T cs / k: Q00 + Q11 and Q10 - Q01
            sin_part += dy * px - dx * py
            top = max(top, abs(x), abs(y))
        var_d = var / k
        tolerance = RANK_TOLERANCE * max(self.span_s, top)
        floor = tolerance * tolerance  # inf on overflow, never OverflowError
        if self.var_s <= floor or var_d <= floor or not (math.isfinite(var_d) and
                                                          math.isfinite(floor)):
            return self._general(targets)
        cos_part, sin_part = cos_part / k, sin_part / k
        trace = math.hypot(cos_part, sin_part)
        angle = math.atan2(sin_part, cos_part)
        c = trace / self.var_s if self.scale else 1.0
        if not math.isfinite(c) or c <= 0:
            c = 1.0
        co, si = c * math.cos(angle), c * math.sin(angle)
        msx, msy = self.mean_s_pair
        # (c R)^T, then mean_d - mean_s @ (c R)^T
        return np.array(((co, si), (-si, co), (mx - (msx * co - msy * si),
                                                my - (msx * si + msy * co))))

    def _general(self, targets: np.ndarray) -> np.ndarray:
        t = similarity_from_correspondences(self.sources, targets, scale=self.scale,
                                            rotation=self.rotation)
        return np.vstack([t.scale * t.rotation.T, np.asarray(t.translation, dtype=float)])


def _check_stages(names: Sequence[str]) -> None:
    unknown = [s for s in names if s not in EDITOR_STAGES]
    if unknown:
        hint = " (retime a plan with laptraj.retime)" if unknown[0] == "retime" else ""
        raise InputError(f"an Editor runs the stages {', '.join(EDITOR_STAGES)}; got "
                         f"{unknown[0]!r}{hint}")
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

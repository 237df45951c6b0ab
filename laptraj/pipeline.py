"""Pipeline configuration and execution.

A pipeline file (YAML) looks like::

    stages: [align, laplace]
    laplace: {hard: false, omega: 100, weights: scale}

``stages`` lists stage names in order; every other top-level key is the name
of a stage and maps parameter names to values. Unknown keys and values of
the wrong type are errors. Command-line flags override the file.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from typing import IO, Any

import numpy as np

from laptraj._records import record
from laptraj._validate import check_points, check_targets, has_duplicates, sample_indices
from laptraj._validate import constraint_weights as check_constraint_weights
from laptraj.constraints import Resolved
from laptraj.constraints.check import check_result
from laptraj.errors import ConstraintError, InputError
from laptraj.io.yamlfile import Located, key_line_of, line_of, load_yaml
from laptraj.report import StageReport, laptraj_warnings, recorded_warnings
from laptraj.stages import DEFAULT_STAGES, STAGES, EditState, Stage
from laptraj.trajectory import Trajectory


@record(frozen=True)
class Pipeline:
    """An ordered list of stages with validated parameters."""

    steps: tuple[tuple[Stage, Mapping[str, Any]], ...]

    @property
    def names(self) -> tuple[str, ...]:
        """The stage names, in order."""
        return tuple(stage.name for stage, _ in self.steps)

    def describe(self) -> dict[str, Any]:
        """The pipeline as plain data (the form a config file takes)."""
        out: dict[str, Any] = {"stages": list(self.names)}
        for stage, params in self.steps:
            if params:
                out[stage.name] = dict(params)
        return out


def read_config(stream: IO[str], source: str) -> dict[str, Any]:
    """Read a pipeline file; structure is checked by :func:`build_pipeline`.

    A file without content (empty, blanks or comments only, or ``null``) is
    refused: it would run the default pipeline, which a file given on
    purpose hardly means.
    """
    data = load_yaml(stream, source)
    if data is None:
        raise InputError(f"{source}: the pipeline file is empty")
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping with 'stages' and stage parameters")
    copy = Located(data)
    copy.line = getattr(data, "line", 0)
    copy.key_lines = getattr(data, "key_lines", None)
    copy.source = source  # an attribute, so no key of the file can stand for it
    return copy


def parse_stage_list(text: str) -> list[str]:
    """Split ``"align,laplace"`` into names (whitespace and empty items ignored)."""
    return [s.strip() for s in text.split(",") if s.strip()]


def build_pipeline(
    config: Mapping[str, Any] | None = None,
    *,
    stages: Sequence[str] | str | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    append: str | None = None,
) -> Pipeline:
    """Validate a configuration and turn it into a :class:`Pipeline`.

    Parameters
    ----------
    config : mapping, optional
        As read by :func:`read_config` (or built in code).
    stages : sequence of str, or str, optional
        Stage names (or one comma-separated text, ``"align,laplace"``);
        override the config's ``stages``.
    overrides : mapping, optional
        ``{stage: {param: value}}`` from the command line; win over the config.
    append : str, optional
        A stage to add at the end when the list does not have it (``--retime``).
    """
    line = getattr(config, "line", 0)
    source = getattr(config, "source", None) or "pipeline"
    located = config
    config = dict(config or {})
    where = f"{source}:{line}" if line else source
    for key in config:
        if key != "stages" and key not in STAGES:
            raise InputError(
                f"{key_line_of(located, key, source) if line else where}: unknown key {key!r} "
                f"(expected 'stages' or a stage name: {', '.join(sorted(STAGES))})"
            )
    if isinstance(stages, str):
        names = parse_stage_list(stages)
    else:
        names = list(stages) if stages is not None else _config_stages(config, where)
    if append is not None and append not in names:
        names.append(append)
    # the list's own line when it is the file's
    _check_stage_list(names, line_of(config.get("stages"), source) if stages is None else source)
    overrides = overrides or {}
    for name in overrides:
        if name not in STAGES:
            raise InputError(f"unknown stage {name!r} (expected one of "
                             f"{', '.join(sorted(STAGES))})")
    # Every section is checked, also for stages this pipeline does not run.
    sections = {name: _section(STAGES[name], config.get(name), where, source)
                for name in STAGES if name in config}
    steps = []
    for name in names:
        stage = STAGES[name]
        params = {**stage.defaults(), **sections.get(name, {})}
        for key, value in overrides.get(name, {}).items():
            if key not in params:
                valid = ", ".join(p.name for p in stage.params) or "none"
                raise InputError(f"unknown parameter {name}.{key} (valid: {valid})")
            params[key] = stage.param(key).validate(value, f"{name}.{key}")
        steps.append((stage, params))
    for name, section in overrides.items():
        if name not in names and section:
            flags = ", ".join(sorted(section))
            raise InputError(f"options for stage {name!r} ({flags}) were given, but the "
                             f"pipeline does not run it (stages: {','.join(names)})")
    return Pipeline(tuple(steps))


def inert_overrides(pipeline: Pipeline, overrides: Mapping[str, Mapping[str, Any]]):
    """The overridden parameters that have no effect in the pipeline's chosen mode.

    Returns
    -------
    list of (Stage, Param, Param, tuple)
        The stage, the parameter given, the parameter it depends on (its
        ``applies_when``) and the values of that parameter under which it acts.
    """
    out = []
    for stage, params in pipeline.steps:
        for key in overrides.get(stage.name, {}):
            param = stage.param(key)
            if param.applies_when is None:
                continue
            name, values = param.applies_when
            if params[name] not in values:
                out.append((stage, param, stage.param(name), values))
    return out


def _config_stages(config: Mapping[str, Any], where: str) -> list[str]:
    raw = config.get("stages", list(DEFAULT_STAGES))
    if isinstance(raw, str):
        raw = parse_stage_list(raw)
    if not isinstance(raw, list) or not all(isinstance(s, str) for s in raw):
        raise InputError(f"{where}: 'stages' must be a list of stage names")
    return list(raw)


def _check_stage_list(names: Sequence[str], source: str) -> None:
    if not names:
        raise InputError(f"{source}: the pipeline has no stages")
    for name in names:
        if name not in STAGES:
            raise InputError(
                f"{source}: unknown stage {name!r} (expected one of {', '.join(sorted(STAGES))})"
            )
        if names.count(name) > 1:
            raise InputError(f"{source}: stage {name!r} is listed more than once")
    if "retime" in names and names[-1] != "retime":
        raise InputError(f"{source}: 'retime' must be the last stage")


def _section(stage: Stage, section: Any, where: str, source: str) -> dict[str, Any]:
    """The validated parameters one config section sets."""
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise InputError(f"{where}: '{stage.name}' must map parameter names to values")
    at = line_of(section, source)
    out = {}
    valid = {p.name for p in stage.params}
    for key, value in section.items():
        if key not in valid:
            names = ", ".join(p.name for p in stage.params) or "none"
            raise InputError(f"{at}: unknown parameter {stage.name}.{key} (valid: {names})")
        out[key] = stage.param(key).validate(value, f"{at}: {stage.name}.{key}")
    return out


def run_pipeline(pipeline: Pipeline, trajectory: Trajectory, resolved: Resolved, *,
                 check: bool = True) -> EditState:
    """Run every stage in order on a trajectory and its resolved constraints.

    The returned state's ``reports`` hold one :class:`~laptraj.report.StageReport`
    per stage. With ``check`` (the default) the final points are checked
    against every constraint (:func:`laptraj.constraints.check.check_result`);
    ``check=False`` is for internal runs whose result is not the edit (the
    alignment ``metrics`` and ``compare`` measure against).
    """
    state = EditState.start(
        trajectory.points,
        resolved.indices,
        resolved.targets,
        resolved.weights,
        resolved.align_mask,
        trajectory.times,
        resolved,
    )
    if trajectory.orientation is not None:
        from laptraj.orientation import OrientationState, orientation_constraints

        state = state.replace(orientation=OrientationState.start(
            trajectory.orientation, *orientation_constraints(resolved)))
    check_supported(pipeline, resolved)
    only_orientation = resolved.kinds == {"orientation"}
    for stage, params in pipeline.steps:
        if stage.needs_constraints and resolved.count == 0:
            raise ConstraintError(f"stage {stage.name!r} needs at least one constraint, got none")
        if only_orientation and stage.needs_constraints and not stage.edits_orientation:
            # Only orientation constraints: a positional stage would keep the positions.
            report = StageReport(stage.name, 0.0, {"skipped": "no positional constraints"})
            state = state.replace(reports=(*state.reports, report))
            continue
        state = run_stage(stage, params, state)
    if check and pipeline.steps:
        # Every guarantee is checked on the final result, before anything is written.
        check_result(resolved, state.points, pipeline.steps[-1][0].name)
    return state


def result_trajectory(state: EditState, trajectory: Trajectory) -> Trajectory:
    """The edited trajectory: ``trajectory``'s columns with the state's points
    (and orientations, for a pose trajectory)."""
    result = trajectory.with_points(state.points)
    if state.orientation is not None:
        result = result.with_orientation(state.orientation.current)
    return result


def timed_output(state: EditState, trajectory: Trajectory, context: Any = None):
    """What to write for a timed result (a :class:`laptraj.io.registry.Output`):
    ``t``, positions, then for a pose trajectory the quaternion columns, ``v_*``,
    ``a_*`` and the angular rate columns."""
    from laptraj.io.registry import Output

    names = list(trajectory.coordinate_columns)
    if state.orientation is None:
        return Output.of_timed(state.timed, names, context)
    header, table = state.timed.columns(names, trajectory.orientation_columns,
                                        trajectory.orientation_scalar_first)
    return Output(header, table, "t", names, np.asarray(state.timed.velocities),
                  np.asarray(state.timed.accelerations), context,
                  exact=tuple(trajectory.orientation_columns or ()))


def run_stage(stage: Stage, params: Mapping[str, Any], state: EditState) -> EditState:
    """Run one stage, timing it and adding its report to ``state.reports``.

    The warnings it issues are recorded in the report and issued again.
    """
    start = time.perf_counter()
    with recorded_warnings() as caught:
        out = stage.run(state.replace(figures={}), params)
    seconds = time.perf_counter() - start
    report = StageReport(stage.name, seconds, out.figures, laptraj_warnings(caught))
    return out.replace(figures={}, reports=(*state.reports, report))


@record(frozen=True)
class EditResult:
    """The result of :func:`edit`.

    Attributes
    ----------
    points : ndarray, shape (n, d)
        The edited trajectory.
    reference : ndarray, shape (n, d)
        The reference the shape-preserving stages compared against: the
        input, aligned when ``align`` ran.
    reports : tuple of StageReport
        One report per stage, in order (see :mod:`laptraj.report`).
    original : ndarray, shape (n, d)
        The input trajectory.
    timed : TimedTrajectory or None
        The time-parameterized result, when the pipeline ends with ``retime``.
    """

    points: np.ndarray
    reference: np.ndarray
    reports: tuple[StageReport, ...]
    original: np.ndarray
    timed: Any = None

    def report(self, stage: str) -> StageReport:
        """The report of the stage called ``stage``."""
        for r in self.reports:
            if r.stage == stage:
                return r
        raise KeyError(f"no stage {stage!r} ran (stages: "
                       f"{', '.join(r.stage for r in self.reports)})")


def check_supported(pipeline: Pipeline, resolved: Resolved) -> None:
    """Raise ConstraintError when a stage does not honour a kind of constraint present."""
    for stage, params in pipeline.steps:
        supports, how = stage_supports(stage, params)
        missing = sorted(resolved.kinds - supports)
        if missing:
            where = first_where(resolved, missing[0])
            raise ConstraintError(
                f"{where}stage {stage.name!r}{how} does not support {missing[0]} constraints "
                f"(it supports: {', '.join(sorted(supports))}); leave it out of the "
                "stages or drop those constraints")


def stage_supports(stage: Stage, params: Mapping[str, Any]) -> tuple[frozenset[str], str]:
    """The kinds ``stage`` honours with ``params``, and how they narrow it (`` with ...``)."""
    narrowed = stage.narrow(params) if stage.narrow is not None else None
    return narrowed if narrowed is not None else (stage.supports, "")


def first_where(resolved: Resolved, kind: str) -> str:
    """``file:line: entry: `` of the first constraint of ``kind``, if known."""
    blocks: dict[str, Sequence[Any]] = {"ball": resolved.balls, "region": resolved.regions,
              "direction": resolved.directions, "obstacle": resolved.obstacles,
              "bounds": (resolved.bounds,) if resolved.bounds is not None else ()}
    for block in blocks.get(kind, ()):
        return f"{block.where}: "
    return ""


def edit(
    points,
    indices,
    targets,
    *,
    stages: Sequence[str] | str = DEFAULT_STAGES,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    constraint_weights=None,
    times=None,
    weights=None,
) -> EditResult:
    """Run a pipeline on arrays: the library form of ``laptraj edit``.

    Parameters
    ----------
    points : array-like, shape (n, d)
    indices : array-like of int, shape (k,)
        Constrained samples (negative values count from the end).
    targets : array-like, shape (k, d)
    stages : sequence of str, or str
        Stage names, default ``("align", "laplace", "arap")``; or one
        comma-separated text (``"align,laplace"``).
    params : mapping, optional
        ``{stage: {param: value}}``.
    constraint_weights : array-like, shape (k,), optional
        Per-constraint weights of soft constraints, positive finite (default
        1); the Laplacian weighting scheme is ``params={"laplace": {"weights":
        ...}}``.
    times : array-like, shape (n,), optional
    weights : array-like, shape (k,), optional
        Deprecated name of ``constraint_weights`` (warns with a
        ``DeprecationWarning``).

    Returns
    -------
    EditResult
        ``.points`` is the result, ``.reference`` the aligned reference,
        ``.reports`` one :class:`~laptraj.report.StageReport` per stage.
    """
    if weights is not None:
        if constraint_weights is not None:
            raise InputError("edit() takes constraint_weights, not both it and its old name "
                             "weights")
        warnings.warn("edit(weights=...) is renamed constraint_weights=...; weights= will be "
                      "removed", DeprecationWarning, stacklevel=2)
        constraint_weights = weights
    points = check_points(points, min_samples=2)
    n, d = points.shape
    idx = sample_indices(indices, n, "constraint")
    if has_duplicates(idx):
        raise ConstraintError("constraint indices must be unique")
    tg = check_targets(targets, len(idx), d)
    w = check_constraint_weights(constraint_weights, len(idx))
    order = np.argsort(idx, kind="stable")
    resolved = Resolved(idx[order], tg[order], w[order], np.ones(len(idx), dtype=bool))
    columns = tuple(f"x{j}" for j in range(d))
    trajectory = Trajectory(columns, points, None if times is None else np.asarray(times, float))
    trajectory.validate("points")
    pipeline = build_pipeline(stages=stages, overrides=params)
    state = run_pipeline(pipeline, trajectory, resolved)
    return EditResult(state.points, state.reference, state.reports, state.original, state.timed)

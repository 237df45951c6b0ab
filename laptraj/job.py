"""One file through the pipeline: read, resolve, run, render.

The path every command that edits one trajectory takes (``laptraj edit``,
``laptraj retime``, each file of ``laptraj batch``, and the inputs of
``compare`` and ``metrics``):

1. :func:`read_trajectory_file` reads a trajectory in any registered format
   (a bag folder included) with the options of :func:`read_options` (the
   pose options ``--orientation`` and ``--normalize`` among them);
   :func:`read_constraints_file` reads constraints, YAML or CSV by the file
   name (:func:`constraints_format`).
2. :func:`laptraj.constraints.resolve` turns them into the canonical form
   (:func:`load` does 1 and 2 for a file).
3. :func:`build` makes the pipeline from a config, a stage list and
   overrides; :func:`run` checks that its stages get the constraints they
   need and runs it, naming the constraints file in constraint errors.
4. :func:`result_output` chooses what is written (the timed trajectory when
   the pipeline retimed, else the edited one); :func:`render` encodes it.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Mapping, Sequence
from typing import IO, Any

from laptraj.constraints import ConstraintSet, Resolved, empty, read_constraints, resolve
from laptraj.errors import ConstraintError, InputError, LaptrajError
from laptraj.io import registry
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.pipeline import (
    Pipeline,
    build_pipeline,
    check_supported,
    parse_stage_list,
    result_trajectory,
    run_pipeline,
    timed_output,
)
from laptraj.stages import EditState
from laptraj.trajectory import Trajectory, orientation_choice


def constraints_format(name: str) -> str:
    """``"csv"`` for a ``*.csv`` constraints file, else ``"yaml"``."""
    return "csv" if name.lower().endswith(".csv") else "yaml"


def read_constraints_file(stream: IO[str], name: str) -> ConstraintSet:
    """Read a constraints file, YAML or CSV by its name (:func:`constraints_format`)."""
    return read_constraints(stream, name, constraints_format(name))


def read_options(path: str | None = None, *, topic: str | None = None,
                 columns: tuple[str, ...] | None = None, orientation: Any = None,
                 normalize: bool = False) -> ReadOptions:
    """The reader's options, the pose options checked (the same for every command).

    ``orientation`` is the ``--orientation`` value: None (the columns
    ``qx, qy, qz, qw`` if present), ``"none"`` or False (no orientation), or
    four column names (``"qw,qx,qy,qz"``, see
    :func:`laptraj.trajectory.orientation_layout`); ``normalize`` accepts and
    normalises quaternions that are not unit.

    Raises
    ------
    InputError
        When ``orientation`` does not name four different columns.
    """
    return ReadOptions(path=path, topic=topic, columns=columns,
                       orientation=orientation_choice(orientation), normalize=normalize)


def load(path: str, name: str, constraints: ConstraintSet | None = None,
         fmt: str | None = None, options: ReadOptions | None = None) -> tuple[Loaded, Resolved]:
    """Read a trajectory file (:func:`read_trajectory_file`) and resolve ``constraints``
    (none by default) against it."""
    loaded = read_trajectory_file(path, name, fmt, options)
    return loaded, resolve(empty() if constraints is None else constraints, loaded.trajectory)


def read_trajectory_file(path: str, name: str, fmt: str | None = None,
                         options: ReadOptions | None = None) -> Loaded:
    """Read the trajectory file (or bag folder) ``path``; messages call it ``name``.

    The format is ``fmt``, else detected from the content and the name.
    """
    options = options or ReadOptions(path=path)
    folder = registry.folder_format(path)
    if folder is not None and fmt in (None, folder.name):
        return folder.read(None, name, options)  # type: ignore[arg-type]
    if os.path.isdir(path):
        raise InputError(f"{name}: is a folder, expected a file")
    with open(path, "rb") as stream:
        return registry.load(stream, name, fmt, options)


def build(config: Mapping[str, Any] | None = None, stages: str | Sequence[str] | None = None,
          overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Pipeline:
    """The pipeline of a config, a stage list (``"align,laplace"`` or names) and overrides.

    A ``retime.method`` override without ``retime`` in the stages adds the
    time-parameterization stage at the end (``laptraj edit --retime METHOD``).
    """
    overrides = dict(overrides or {})
    names = parse_stage_list(stages) if isinstance(stages, str) else stages
    append = "retime" if "method" in overrides.get("retime", {}) else None
    return build_pipeline(config, stages=names or None, overrides=overrides, append=append)


def run(pipeline: Pipeline, trajectory: Trajectory, resolved: Resolved, *,
        trajectory_name: str, constraints_name: str | None = None) -> EditState:
    """Run the pipeline on one trajectory; its errors name the file they are about.

    Raises
    ------
    ConstraintError
        A stage needs constraints and there are none, a stage does not
        support a kind of constraint given, or a stage's constraint check
        fails (the message starts with ``constraints_name``).
    LaptrajError
        Any other error of a stage, its message starting with ``trajectory_name``.
    """
    needs = [stage.name for stage, _ in pipeline.steps if stage.needs_constraints]
    if needs and resolved.count == 0:
        if constraints_name is None:
            raise ConstraintError(f"{trajectory_name}: no constraints given; "
                                  f"stage {needs[0]!r} needs some (-c FILE)")
        raise ConstraintError(f"{constraints_name}: no constraints; "
                              f"stage {needs[0]!r} needs at least one")
    check_supported(pipeline, resolved)
    if any(stage.name == "retime" for stage, _ in pipeline.steps):
        check_timed_columns(trajectory, trajectory_name)
    try:
        with blas_threads_for(trajectory):
            return run_pipeline(pipeline, trajectory, resolved)
    except LaptrajError as exc:
        # A stage's error names no file: constraint errors are about the
        # constraints file, every other one (overflow, a solver's) about the
        # trajectory.
        if isinstance(exc, ConstraintError):
            where = constraints_name or "constraints"
        else:
            where = trajectory_name
        if str(exc).startswith(f"{where}:"):
            raise
        exc.args = (f"{where}: {exc}",)
        raise exc.with_traceback(None) from None


#: Samples x coordinates from which a run keeps BLAS on one thread.
ONE_BLAS_THREAD_CELLS = 100_000


def blas_threads_for(trajectory: Trajectory) -> contextlib.AbstractContextManager[None]:
    """One BLAS thread for a large trajectory, else BLAS as it is.

    The (n, d) x (d, d) products of a large edit (align's transform) gain
    nothing from OpenBLAS's threads, which spin when the cores are shared:
    measured at n = 1e6, 0.3 to 3.2 s threaded against 0.15 to 0.7 s on one
    thread, with identical results. Small trajectories never start BLAS
    threads, so they skip loading the control.
    """
    if trajectory.n * max(1, trajectory.d) < ONE_BLAS_THREAD_CELLS:
        return contextlib.nullcontext()
    from laptraj.solvers.blas_threads import one_blas_thread

    return one_blas_thread()


def check_timed_columns(trajectory: Trajectory, trajectory_name: str) -> None:
    """Refuse, before any work, a trajectory whose timed output would repeat a column name.

    A timed output adds ``t``, ``v_<axis>`` and ``a_<axis>`` (and for a pose
    trajectory the angular rate columns) to the coordinates; a coordinate
    column already named like one of them cannot be written.
    """
    names = list(trajectory.coordinate_columns)
    added = ["t", *(f"v_{n}" for n in names), *(f"a_{n}" for n in names)]
    if trajectory.orientation_columns:
        from laptraj.pose_timing import ANGULAR_COLUMNS

        added += ANGULAR_COLUMNS
    kept = [*names, *(trajectory.orientation_columns or ())]
    header = [*kept, *added]
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise InputError(
            f"{trajectory_name}: the timed output's column names would repeat: "
            f"{', '.join(repeated)} (retiming adds t, v_<axis> and a_<axis> columns to the "
            f"coordinates {', '.join(names)}); rename the trajectory's column(s)")


def result_output(state: EditState, loaded: Loaded) -> Output:
    """What to write: the timed trajectory if the pipeline retimed, else the edited one."""
    trajectory = loaded.trajectory
    if state.timed is not None:
        return timed_output(state, trajectory, loaded.context)
    return Output.of_trajectory(result_trajectory(state, trajectory), loaded.context)


def render(state: EditState, loaded: Loaded, precision: int | None = None) -> bytes:
    """The result of a run, encoded in the input's format (:func:`result_output`)."""
    buffer = io.BytesIO()
    registry.get(loaded.format).write(buffer, result_output(state, loaded), precision)
    return buffer.getvalue()

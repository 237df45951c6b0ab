"""The stage interface: an edit state, parameter declarations and a stage.

A stage is a function ``(state, params) -> state``. It declares its
parameters (name, type, default, allowed values, command-line flag), so the
pipeline can validate configuration files and the command line can offer
flags without either knowing about the stage.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from laptraj._records import record
from laptraj._validate import check_fixed, check_problem  # noqa: F401 (re-exported)
from laptraj.errors import InputError, excerpt
from laptraj.report import StageReport

_ARRAY_FIELDS = ("points", "reference", "original", "indices", "targets", "weights",
                 "align_mask", "times")


def _frozen(value: Any) -> np.ndarray:
    """``value`` as a read-only array: itself if already read-only, else a read-only copy."""
    array = np.asarray(value)
    base = array.base
    if array.flags.writeable or isinstance(base, np.ndarray) and base.flags.writeable:
        array = array.copy()
        array.setflags(write=False)
    return array


@record(frozen=True)
class EditState:
    """What flows from stage to stage.

    Attributes
    ----------
    points : ndarray, shape (n, d)
        The current trajectory (the result so far).
    reference : ndarray, shape (n, d)
        The reference the shape-preserving stages compare against: the input
        trajectory, replaced by its aligned copy once ``align`` has run.
    original : ndarray, shape (n, d)
        The input trajectory, never changed.
    indices : ndarray of int, shape (k,)
        Constrained sample indices, sorted, unique, non-negative.
    targets : ndarray, shape (k, d)
        Target position of each constrained sample.
    weights : ndarray, shape (k,)
        Per-constraint weights (used by soft constraints).
    align_mask : ndarray of bool, shape (k,)
        Which constraints drive the alignment.
    times : ndarray, shape (n,) or None
        The input's time column, if any.
    timed : object or None
        Set by a time-parameterization stage: the timed trajectory to write
        instead of ``points``.
    orientation : OrientationState or None
        The orientations of a pose trajectory and their constraints
        (:class:`laptraj.orientation.OrientationState`); None without any.
    figures : mapping
        The figures of the stage now running: a stage returns
        ``state.replace(points=..., figures={...})`` and the pipeline moves
        them into that stage's report (see :mod:`laptraj.report`).
    reports : tuple of StageReport
        One report per stage run so far, in order.
    """

    points: np.ndarray
    reference: np.ndarray
    original: np.ndarray
    indices: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    align_mask: np.ndarray
    times: np.ndarray | None = None
    timed: Any = None
    figures: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    reports: tuple[StageReport, ...] = ()
    orientation: Any = None
    #: The whole resolved constraint system (:class:`laptraj.constraints.System`),
    #: with the kinds beyond equality rows; None when built from arrays alone.
    system: Any = None

    def __post_init__(self) -> None:
        # Read-only arrays, as TimedTrajectory's: a stage that wants to change
        # one makes its own copy, so no stage can change another's input (at
        # the start, points, reference and original are one array).
        for name in _ARRAY_FIELDS:
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _frozen(value))

    def replace(self, **changes: Any) -> EditState:
        """Return a copy with some fields replaced.

        As :func:`dataclasses.replace`, but only the arrays given are frozen
        again: the others are read-only already (a stage replaces fields
        several times per run, thousands of times in a batch).
        """
        unknown = changes.keys() - _FIELDS
        if unknown:
            raise TypeError(f"EditState has no field {sorted(unknown)[0]!r}")
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        for name, value in changes.items():
            if name in _ARRAY_FIELDS and value is not None:
                value = _frozen(value)
            object.__setattr__(new, name, value)
        return new

    @classmethod
    def start(
        cls,
        points: np.ndarray,
        indices: np.ndarray,
        targets: np.ndarray,
        weights: np.ndarray | None = None,
        align_mask: np.ndarray | None = None,
        times: np.ndarray | None = None,
        system: Any = None,
    ) -> EditState:
        """Build the state a pipeline starts from."""
        points = np.asarray(points, dtype=float)
        indices = np.asarray(indices, dtype=np.intp)
        targets = np.asarray(targets, dtype=float).reshape(len(indices), points.shape[1])
        if weights is None:
            weights = np.ones(len(indices))
        if align_mask is None:
            align_mask = np.ones(len(indices), dtype=bool)
        return cls(
            points=points,
            reference=points,
            original=points,
            indices=indices,
            targets=targets,
            weights=np.asarray(weights, dtype=float),
            align_mask=np.asarray(align_mask, dtype=bool),
            times=times,
            system=system,
        )


@record(frozen=True)
class Param:
    """One parameter of a stage.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str`` or ``"floats"``
    (one number or a list of numbers, e.g. per-axis limits). ``flag`` is the
    command-line flag of ``laptraj edit`` that sets it (``None`` for none);
    a boolean flag may be given as ``"--on/--off"``. ``applies_when`` is
    ``(name, values)`` for a parameter that has an effect only when the
    stage's parameter ``name`` is one of ``values`` (``omega`` only with
    ``hard: false``); giving it on the command line otherwise is a usage
    error (:func:`laptraj.pipeline.inert_overrides`).
    """

    name: str
    kind: Any
    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    minimum: float | None = None
    exclusive_minimum: bool = False
    flag: str | None = None
    #: Largest accepted value (iteration counts are bounded so that bounded
    #: input takes bounded time; weights so the solvers can represent them).
    maximum: float | None = None
    applies_when: tuple[str, tuple[Any, ...]] | None = None

    def validate(self, value: Any, where: str) -> Any:
        """Check one value (from YAML or the command line) and normalize it."""
        if value is None and self.default is None:
            return None
        kind = self.kind
        if kind is bool:
            if not isinstance(value, bool):
                raise InputError(f"{where}: expected true or false, got {excerpt(value)}")
            return value
        if kind is str:
            if not isinstance(value, str):
                raise InputError(f"{where}: expected a string, got {excerpt(value)}")
            if self.choices and value not in self.choices:
                raise InputError(
                    f"{where}: expected one of {', '.join(self.choices)}, got {excerpt(value)}"
                )
            return value
        if kind == "floats":
            values = value if isinstance(value, (list, tuple)) else [value]
            if not values:
                raise InputError(f"{where}: expected one or more numbers, got an empty list")
            return tuple(self._number(v, float, where) for v in values)
        return self._number(value, kind, where)

    def _number(self, value: Any, kind: type, where: str) -> Any:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {excerpt(value)}")
        if kind is int:
            if isinstance(value, float) and not value.is_integer():
                raise InputError(f"{where}: expected a whole number, got {excerpt(value)}")
            value = int(value)
        else:
            try:
                value = float(value)
            except OverflowError:  # an integer beyond the float range
                raise InputError(f"{where}: expected a finite number, got "
                                 f"{excerpt(value)}") from None
            if not math.isfinite(value):
                raise InputError(f"{where}: expected a finite number, got {excerpt(value)}")
        if self.minimum is not None:
            low = self.minimum
            if value < low or (self.exclusive_minimum and value == low):
                relation = "greater than" if self.exclusive_minimum else "at least"
                raise InputError(f"{where}: must be {relation} {low:g}, got {excerpt(value)}")
        if self.maximum is not None and value > self.maximum:
            raise InputError(f"{where}: must be at most {self.maximum:g}, got {excerpt(value)}")
        return value


@record(frozen=True)
class Stage:
    """A named step of the edit pipeline."""

    name: str
    run: Callable[[EditState, Mapping[str, Any]], EditState]
    params: tuple[Param, ...]
    help: str
    needs_constraints: bool = True
    #: The constraint kinds (names in ``System.kinds``) this stage honours;
    #: the pipeline refuses the others with an error naming stage and kind.
    supports: frozenset[str] = frozenset({"position"})
    #: ``narrow(params)``: None, or ``(kinds, how)`` when these parameters
    #: support fewer kinds (``how`` names them in the error, e.g.
    #: `` with method 'svd'``).
    narrow: Callable[[Mapping[str, Any]], tuple[frozenset[str], str] | None] | None = None
    #: Acts on the orientations of a pose trajectory (align, laplace, shear); the
    #: other stages act on positions only, and are skipped when every
    #: constraint is an orientation constraint (the positions keep the reference).
    edits_orientation: bool = False

    def defaults(self) -> dict[str, Any]:
        """The default value of every parameter."""
        return {p.name: p.default for p in self.params}

    def param(self, name: str) -> Param:
        """The parameter called ``name``."""
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)


_FIELDS = frozenset(f.name for f in dataclasses.fields(EditState))

"""What a kind of constraint is: the keys it reads and how it compiles.

See :mod:`laptraj.constraints.kinds` for how to add one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from laptraj._records import record
from laptraj.constraints.spec import Constraint
from laptraj.constraints.system import Builder, System
from laptraj.constraints.values import check_dimension
from laptraj.trajectory import Trajectory


@record
class Context:
    """What a kind's ``compile`` sees while one file is resolved."""

    builder: Builder
    trajectory: Trajectory
    order: list[int] | None
    #: The entry being compiled and its resolved sample (entry kinds only).
    constraint: Constraint | None = None
    sample: int = -1

    def vector(self, values: tuple[float, ...], where: str) -> np.ndarray:
        """A point or direction of the file in the trajectory's coordinate order."""
        if self.order is not None and len(values) == len(self.order):
            values = tuple(values[j] for j in self.order)
        check_dimension(len(values), self.trajectory.d, where, self.trajectory.coordinate_columns)
        return np.array(values, dtype=float)


@record(frozen=True)
class Kind:
    """One kind of constraint.

    Attributes
    ----------
    name : str
        How the registry and ``Constraint.parts`` / ``ConstraintSet.parts`` name it.
    entry_keys : tuple of str
        Keys of a ``constraints:`` entry this kind reads.
    top_keys : tuple of str
        Top-level keys of the file this kind reads.
    places : bool
        The kind says where its sample goes (``position``, ``region``): an
        entry may have at most one such kind.
    read : callable, optional
        ``read(mapping, where) -> value``: called with the entry (or the whole
        file mapping) when it has one of the kind's keys; checks the values
        (``InputError`` naming ``where``) and returns what to store in
        ``parts[name]``.
    compile : callable, optional
        ``compile(value, context)``: adds the kind's rows/blocks to
        ``context.builder`` (entry kinds get ``context.constraint`` and
        ``context.sample``).
    check : callable, optional
        ``check(system, context)``: cross-checks after the whole file is
        compiled (a target inside an obstacle, ...); raises ConstraintError.
    """

    name: str
    entry_keys: tuple[str, ...] = ()
    top_keys: tuple[str, ...] = ()
    places: bool = False
    read: Callable[[dict[str, Any], str], Any] | None = None
    compile: Callable[[Any, Context], None] | None = None
    check: Callable[[System, Context], None] | None = None

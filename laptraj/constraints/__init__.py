"""Constraints: reading them and resolving them into one canonical form.

- :mod:`~laptraj.constraints.spec`: constraints as written (``Constraint``,
  ``ConstraintSet``);
- :mod:`~laptraj.constraints.read`: the YAML and CSV forms;
- :mod:`~laptraj.constraints.kinds`: one module per kind (position and
  tolerance balls, region, direction, bounds, obstacles, closed) and the
  registry; its docstring says how to add a kind;
- :mod:`~laptraj.constraints.system`: the canonical form (``System``, also
  called ``Resolved``): equality rows, per-sample convex blocks, path-wide
  bounds and keep-out sets, flags;
- :mod:`~laptraj.constraints.resolve`: compiling a set for one trajectory.
"""

from laptraj.constraints.read import read_constraints
from laptraj.constraints.resolve import resolve
from laptraj.constraints.spec import Constraint, ConstraintSet, empty
from laptraj.constraints.system import Ball, Box, Direction, Obstacle, Resolved, System

__all__ = ["Ball", "Box", "Constraint", "ConstraintSet", "Direction", "Obstacle", "Resolved",
           "System", "empty", "read_constraints", "resolve"]

"""The registry of constraint kinds.

Every kind is one module defining ``KIND`` (a :class:`~.base.Kind`): the
keys it reads (of a ``constraints:`` entry, or top-level), a ``read``
that checks them and returns plain values (``InputError`` naming file, line
and entry), a ``compile`` that adds them to the canonical form
(:class:`~laptraj.constraints.system.System`, through the
:class:`~laptraj.constraints.system.Builder`), and an optional ``check``
across the compiled system.

To add a kind:

1. write ``laptraj/constraints/kinds/NAME.py`` with ``KIND = Kind(name=...,
   entry_keys=(...) or top_keys=(...), read=..., compile=...)``. A kind
   with no canonical block stores its data with
   ``ctx.builder.extra.setdefault(NAME, []).append(...)``; it then shows up
   in ``System.extra[NAME]`` and in ``System.kinds``;
2. add ``NAME.KIND`` to :data:`KINDS` below;
3. list ``NAME`` in the ``supports`` of every stage that honours it
   (:class:`laptraj.stages.base.Stage`); the other stages refuse it with
   an error naming the stage and the kind.
"""

from __future__ import annotations

from laptraj.constraints.kinds import (
    bounds,
    closed,
    direction,
    hold,
    obstacles,
    orientation,
    position,
    region,
)
from laptraj.constraints.kinds.base import Context, Kind

KINDS: dict[str, Kind] = {
    kind.name: kind
    for kind in (
        position.KIND,
        region.KIND,
        direction.KIND,
        bounds.KIND,
        obstacles.KIND,
        closed.KIND,
        orientation.KIND,
        hold.KIND,
    )
}

__all__ = ["KINDS", "Context", "Kind"]

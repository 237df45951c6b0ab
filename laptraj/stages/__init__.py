"""The stage registry: every stage of ``laptraj edit``, by name.

Adding a stage is one module defining ``STAGE`` plus one line here.
"""

from __future__ import annotations

from laptraj.stages import align, arap, laplace, retime, shear, smooth
from laptraj.stages.base import EditState, Param, Stage

STAGES: dict[str, Stage] = {
    stage.name: stage
    for stage in (
        align.STAGE,
        laplace.STAGE,
        arap.STAGE,
        smooth.STAGE,
        shear.STAGE,
        retime.STAGE,
    )
}

#: The stages ``laptraj edit`` runs when none are named.
DEFAULT_STAGES: tuple[str, ...] = ("align", "laplace", "arap")

__all__ = ["DEFAULT_STAGES", "STAGES", "EditState", "Param", "Stage"]

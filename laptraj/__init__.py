"""laptraj: edit recorded robot trajectories by Laplacian mesh optimization.

Move chosen samples of a trajectory to new positions while the rest keeps
its shape: similarity alignment (:func:`align`), Laplacian editing
(:func:`laplace`), relaxed as-rigid-as-possible post-processing
(:func:`arap`), baselines (:func:`smooth`, :func:`shear`), time
parameterization (:func:`retime`), and the stages registered in :data:`laptraj.stages.STAGES`.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING

__version__ = "0.1.0"

#: Public name -> module defining it. The modules are imported on first use, so
#: ``import laptraj`` (and a command that needs only numpy) does not pay for
#: the solvers, stages and formats it does not use.
_EXPORTS = {
    "read_constraints": "laptraj.constraints",
    "resolve": "laptraj.constraints",
    "Editor": "laptraj.editor",
    "ConstraintError": "laptraj.errors",
    "InputError": "laptraj.errors",
    "LaptrajError": "laptraj.errors",
    "SolverError": "laptraj.errors",
    "read_trajectory": "laptraj.io",
    "write_trajectory": "laptraj.io",
    "EditResult": "laptraj.pipeline",
    "build_pipeline": "laptraj.pipeline",
    "edit": "laptraj.pipeline",
    "run_pipeline": "laptraj.pipeline",
    "StageReport": "laptraj.report",
    "LimitRepairWarning": "laptraj.retime",
    "TimedTrajectory": "laptraj.retime",
    "retime": "laptraj.retime",
    "ArapReport": "laptraj.solvers.arap",
    "arap": "laptraj.solvers.arap",
    "arap_cost": "laptraj.solvers.arap",
    "length_ratios": "laptraj.solvers.arap",
    "segment_angles": "laptraj.solvers.arap",
    "Similarity": "laptraj.stages.align",
    "align": "laptraj.stages.align",
    "similarity_from_correspondences": "laptraj.stages.align",
    "LaplaceSystem": "laptraj.stages.laplace",
    "differential_coordinates": "laptraj.stages.laplace",
    "laplace": "laptraj.stages.laplace",
    "laplacian_matrix": "laptraj.stages.laplace",
    "shear": "laptraj.stages.shear",
    "smooth": "laptraj.stages.smooth",
    "Trajectory": "laptraj.trajectory",
}

if TYPE_CHECKING:
    from laptraj.constraints.read import read_constraints
    from laptraj.constraints.resolve import resolve
    from laptraj.editor import Editor
    from laptraj.errors import ConstraintError, InputError, LaptrajError, SolverError
    from laptraj.io import read_trajectory, write_trajectory
    from laptraj.pipeline import EditResult, build_pipeline, edit, run_pipeline
    from laptraj.report import StageReport
    from laptraj.retime import LimitRepairWarning, TimedTrajectory, retime
    from laptraj.solvers.arap import ArapReport, arap, arap_cost, length_ratios, segment_angles
    from laptraj.stages.align import Similarity, align, similarity_from_correspondences
    from laptraj.stages.laplace import (
        LaplaceSystem,
        differential_coordinates,
        laplace,
        laplacian_matrix,
    )
    from laptraj.stages.shear import shear
    from laptraj.stages.smooth import smooth
    from laptraj.trajectory import Trajectory


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'laptraj' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


class _Package(types.ModuleType):
    """``laptraj.retime`` is the function even after the ``laptraj.retime`` package loads.

    Importing a submodule binds it as an attribute of its parent; the
    function of the same name, exported here, must win as it did when it was
    imported eagerly.
    """

    @property
    def retime(self):
        from laptraj.retime import retime

        return retime

    @retime.setter
    def retime(self, value):  # the import system binding the submodule: keep the function
        pass


sys.modules[__name__].__class__ = _Package

__all__ = [
    "ArapReport",
    "ConstraintError",
    "EditResult",
    "Editor",
    "InputError",
    "LaplaceSystem",
    "LaptrajError",
    "LimitRepairWarning",
    "Similarity",
    "SolverError",
    "StageReport",
    "TimedTrajectory",
    "Trajectory",
    "align",
    "arap",
    "arap_cost",
    "build_pipeline",
    "differential_coordinates",
    "edit",
    "laplace",
    "laplacian_matrix",
    "length_ratios",
    "read_constraints",
    "read_trajectory",
    "resolve",
    "retime",
    "run_pipeline",
    "segment_angles",
    "shear",
    "similarity_from_correspondences",
    "smooth",
    "write_trajectory",
]

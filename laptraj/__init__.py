"""laptraj: edit recorded robot trajectories by Laplacian mesh optimization.

Move chosen samples of a trajectory to new positions while the rest keeps
its shape: similarity alignment (:func:`align`), Laplacian editing
(:func:`laplace`), relaxed as-rigid-as-possible post-processing
(:func:`arap`), baselines (:func:`smooth`, :func:`shear`), time
parameterization (:func:`retime`), and the stages registered in :data:`laptraj.stages.STAGES`.
"""

from laptraj.constraints import read_constraints, resolve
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

__version__ = "0.1.0"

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

"""Readers and writers for trajectories, constraints and pipeline files.

Trajectory formats are registered in :mod:`laptraj.io.registry`, one module
each (CSV, YAML, ROS message YAML, NumPy, ...). Readers and writers work on
binary streams (text formats decode inside), so files, stdin/stdout and
tests share one code path, and a reader says which format it found. Numbers
are written deterministically: the shortest string that reads back to the
same float, or a fixed number of significant digits.
"""

from laptraj.io.atomic import write_atomic
from laptraj.io.formats import (
    FORMATS,
    format_from_name,
    load_trajectory,
    read_trajectory,
    write_output,
    write_table,
    write_trajectory,
)
from laptraj.io.registry import Loaded, Output, ReadOptions

__all__ = [
    "FORMATS",
    "Loaded",
    "Output",
    "ReadOptions",
    "format_from_name",
    "load_trajectory",
    "read_trajectory",
    "write_output",
    "write_atomic",
    "write_table",
    "write_trajectory",
]

"""Readers and writers for trajectories, constraints and pipeline files.

Readers and writers work on text streams, so files, stdin/stdout and tests
share one code path. Numbers are written deterministically: the shortest
string that reads back to the same float, or a fixed number of significant
digits.
"""

from laptraj.io.atomic import write_atomic
from laptraj.io.formats import (
    FORMATS,
    format_from_name,
    read_trajectory,
    write_table,
    write_trajectory,
)

__all__ = [
    "FORMATS",
    "format_from_name",
    "read_trajectory",
    "write_atomic",
    "write_table",
    "write_trajectory",
]

"""Reading and writing trajectories in any registered format (see :mod:`laptraj.io.registry`).

These are the library's entry points: streams in, streams out. Binary streams
are the contract (text formats decode inside); text streams are accepted
too for the text formats, which keeps ``io.StringIO`` working in tests and
scripts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import IO

import numpy as np

from laptraj.io import registry
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.io.text import number_formatter
from laptraj.trajectory import Trajectory

__all__ = ["FORMATS", "format_from_name", "load_trajectory", "number_formatter",
           "read_trajectory", "write_output", "write_table", "write_trajectory"]

#: Every registered format's name (what ``--format`` takes).
FORMATS: tuple[str, ...] = registry.names()


def format_from_name(name: str | None, given: str | None = None) -> str:
    """The format ``given``, else the one ``name``'s suffix selects, else CSV."""
    if given:
        return registry.get(given).name
    found = registry.by_suffix(name) if name and name != "-" else None
    return found.name if found is not None else "csv"


def load_trajectory(stream: IO[bytes] | IO[str], source: str, fmt: str | None = None,
                    options: ReadOptions | None = None) -> Loaded:
    """Read a trajectory and say which format it was (see :func:`registry.load`)."""
    return registry.load(stream, source, fmt, options)


def read_trajectory(stream: IO[bytes] | IO[str], source: str,
                    fmt: str | None = None, **layout) -> Trajectory:
    """Read a trajectory from a stream.

    Parameters
    ----------
    stream : binary stream (or a text stream, for the text formats)
    source : str
        Name used in error messages (a path, or ``<stdin>``).
    fmt : str or None
        A registered format (``csv``, ``yaml``, ``npy``, ...); None detects
        it from ``source``'s suffix and the content.
    **layout
        ``orientation`` and ``normalize``, passed to :meth:`Trajectory.from_table`.
    """
    return registry.load(stream, source, fmt, ReadOptions(**layout)).trajectory


def write_output(stream: IO[bytes] | IO[str], output: Output, fmt: str = "csv",
                 precision: int | None = None) -> None:
    """Write an :class:`Output` in format ``fmt``."""
    registry.write(stream, output, fmt, precision)


def write_table(stream: IO[bytes] | IO[str], columns: Sequence[str], table: np.ndarray,
                fmt: str = "csv", precision: int | None = None,
                times_key: str | None = None, exact: Sequence[str] = ()) -> None:
    """Write a table of floats with a header.

    ``times_key`` names the time column: it is always written exactly (never
    rounded by ``precision``), and in YAML it goes under its own key instead
    of inside ``points``. The ``exact`` columns (quaternions, which must stay
    unit) are never rounded either.
    """
    output = Output.of_table(columns, table, times_key, exact=tuple(exact))
    registry.write(stream, output, fmt, precision)


def write_trajectory(stream: IO[bytes] | IO[str], trajectory: Trajectory, fmt: str = "csv",
                     precision: int | None = None) -> None:
    """Write a trajectory with its original column names and order."""
    registry.write(stream, Output.of_trajectory(trajectory), fmt, precision)

"""The trajectory value: sampled points, column names, an optional time column
and an optional orientation.

Channel layout: the time column is ``t`` or ``time``; an orientation is a unit
quaternion in four columns, found by the names ``qx, qy, qz, qw`` (scalar
last, any column order in the file) or named explicitly (``--orientation``);
every other column is a position coordinate.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from laptraj._records import record
from laptraj.errors import InputError

TIME_COLUMNS = ("t", "time")

#: The default orientation columns, in the order x, y, z, w (scalar last).
ORIENTATION_COLUMNS = ("qx", "qy", "qz", "qw")


def orientation_choice(value):
    """The orientation a user named: None (find ``qx, qy, qz, qw``), False (the
    word ``none``: every column is a position) or four column names.

    Raises
    ------
    InputError
        When the names are not four different ones (checked before any file is
        read, so a batch refuses a bad ``--orientation`` once).
    """
    if value is None or value is False:
        return value
    if isinstance(value, str) and value.strip().lower() == "none":
        return False
    return tuple(orientation_names(value))


def orientation_names(orientation) -> list[str]:
    """Four different column names from ``"a,b,c,d"`` or a sequence of names."""
    names = orientation.split(",") if isinstance(orientation, str) else list(orientation)
    names = [str(c).strip() for c in names]
    if len(names) != 4 or len(set(names)) != 4 or not all(names):
        raise InputError(f"orientation columns: expected four different column names, "
                         f"got {','.join(names)!r}")
    return names


def orientation_layout(columns, orientation=None, source: str = "input"):
    """The four orientation columns of a file, in the order x, y, z, w.

    Parameters
    ----------
    columns : sequence of str
        All column names of the file.
    orientation : str, sequence of str or False, optional
        None: the columns ``qx, qy, qz, qw`` if the file has them. A string
        ``"a,b,c,d"`` or four names: those columns, listed x, y, z, w (scalar
        last), or w, x, y, z (scalar first) when the first name ends in ``w``
        (``quat_w,quat_x,quat_y,quat_z``). False: no orientation.

    Returns
    -------
    names : tuple of 4 str, or None
        The columns of the x, y, z and w components.
    scalar_first : bool
        The order the columns were given in (the file's convention, used to
        read orientations in constraint files).
    """
    columns = tuple(columns)
    if orientation is False:
        return None, False
    if orientation is None:
        present = [c for c in ORIENTATION_COLUMNS if c in columns]
        if not present:
            return None, False
        if len(present) < 4:
            missing = [c for c in ORIENTATION_COLUMNS if c not in columns]
            raise InputError(
                f"{source}: has orientation column(s) {', '.join(present)} but not "
                f"{', '.join(missing)}: an orientation needs all four of qx, qy, qz, qw "
                "(or name the columns with --orientation)"
            )
        return ORIENTATION_COLUMNS, False
    names = orientation_names(orientation)
    for name in names:
        if name not in columns or name in TIME_COLUMNS:
            raise InputError(f"{source}: orientation column {name!r} is not among the "
                             f"columns ({', '.join(columns)})")
    if names[0].lower().endswith("w"):
        return tuple(names[1:] + names[:1]), True
    return tuple(names), False


@record(frozen=True)
class Trajectory:
    """An ordered list of samples.

    Attributes
    ----------
    columns : tuple of str
        All column names in file order, the time column included.
    points : ndarray, shape (n, d)
        The coordinate columns, in file order.
    times : ndarray, shape (n,) or None
        The time column, if the file has one (``t`` or ``time``).
    orientation : ndarray, shape (n, 4) or None
        Unit quaternions, scalar last ``(x, y, z, w)``, sign-continuous.
    orientation_columns : tuple of 4 str or None
        The file columns holding the x, y, z and w components.
    orientation_scalar_first : bool
        The file's quaternion convention: w, x, y, z (True) or x, y, z, w.
        Orientations in constraint files are read in this convention.
    """

    columns: tuple[str, ...]
    points: np.ndarray
    times: np.ndarray | None = None
    orientation: np.ndarray | None = None
    orientation_columns: tuple[str, ...] | None = None
    orientation_scalar_first: bool = False

    @property
    def time_column(self) -> str | None:
        """Name of the time column, or None."""
        for name in self.columns:
            if name in TIME_COLUMNS:
                return name
        return None

    @property
    def coordinate_columns(self) -> tuple[str, ...]:
        """Names of the position coordinate columns, in file order."""
        skip = {self.time_column, *(self.orientation_columns or ())}
        return tuple(c for c in self.columns if c not in skip)

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.points)

    @property
    def d(self) -> int:
        """Number of coordinates."""
        return self.points.shape[1]

    def with_points(self, points: np.ndarray) -> Trajectory:
        """The same columns, times and orientation with new coordinates."""
        return dataclasses.replace(self, points=np.asarray(points, dtype=float))

    def with_orientation(self, orientation) -> Trajectory:
        """The same trajectory with new quaternions (needs orientation columns)."""
        if self.orientation_columns is None:
            raise InputError("the trajectory has no orientation columns")
        return dataclasses.replace(self, orientation=np.asarray(orientation, dtype=float))

    def table(self) -> np.ndarray:
        """All columns as one ``(n, len(columns))`` array, in file order."""
        time = self.time_column
        if time is None and self.orientation_columns is None:
            return self.points
        out = np.empty((self.n, len(self.columns)))
        if time is not None:
            out[:, self.columns.index(time)] = self.times
        if self.orientation_columns is not None and self.orientation is not None:
            for k, name in enumerate(self.orientation_columns):
                out[:, self.columns.index(name)] = self.orientation[:, k]
        out[:, [self.columns.index(c) for c in self.coordinate_columns]] = self.points
        return out

    @classmethod
    def from_table(cls, columns, table, source: str = "input", *, orientation=None,
                   normalize: bool = False, row_source=None) -> Trajectory:
        """Split a table into time, orientation and coordinates and validate it.

        ``orientation`` chooses the orientation columns (see
        :func:`orientation_layout`); ``normalize`` accepts quaternions that
        are not unit and normalises them; ``row_source(i)`` names the file
        line of sample ``i`` in error messages.
        """
        columns = tuple(columns)
        table = np.asarray(table, dtype=float)
        time_names = [c for c in columns if c in TIME_COLUMNS]
        if len(time_names) > 1:
            raise InputError(f"{source}: more than one time column ({', '.join(time_names)})")
        layout, scalar_first = orientation_layout(columns, orientation, source)
        quaternions = None
        if layout is not None:
            from laptraj.orientation import check_unit

            raw = table[:, [columns.index(c) for c in layout]]
            quaternions = check_unit(raw, source, normalise=normalize, row_source=row_source)
        times = table[:, columns.index(time_names[0])].copy() if time_names else None
        skip = {*time_names, *(layout or ())}
        keep = [j for j, c in enumerate(columns) if c not in skip]
        points = table if len(keep) == len(columns) else table[:, keep]
        trajectory = cls(columns, np.ascontiguousarray(points), times, quaternions, layout,
                         scalar_first)
        trajectory.validate(source)
        return trajectory

    def validate(self, source: str = "input") -> None:
        """Check names, shape, finiteness and time order; raise InputError."""
        if len(set(self.columns)) != len(self.columns):
            seen = [c for c in self.columns if self.columns.count(c) > 1][0]
            raise InputError(f"{source}: column {seen!r} appears more than once")
        if self.points.ndim != 2 or self.points.shape[1] < 1:
            if self.orientation_columns is not None:
                raise InputError(f"{source}: no position columns besides the orientation "
                                 f"({', '.join(self.orientation_columns)})")
            raise InputError(f"{source}: no coordinate columns")
        if self.n < 2:
            raise InputError(f"{source}: expected at least 2 samples, got {self.n}")
        if not np.all(np.isfinite(self.points)):
            raise InputError(f"{source}: non-finite coordinate values")
        if self.times is not None:
            if np.shape(self.times) != (self.n,):
                raise InputError(f"{source}: expected {self.n} times, got shape "
                                 f"{np.shape(self.times)}")
            if not np.all(np.isfinite(self.times)):
                raise InputError(f"{source}: non-finite time values")
            bad = np.flatnonzero(np.diff(self.times) <= 0)
            if bad.size:
                i = int(bad[0]) + 1
                raise InputError(
                    f"{source}: time must increase strictly, but sample {i} has "
                    f"t = {float(self.times[i])!r} after t = {float(self.times[i - 1])!r}"
                )
        if self.orientation is not None or self.orientation_columns is not None:
            self._validate_orientation(source)

    def _validate_orientation(self, source: str) -> None:
        q = self.orientation
        if self.orientation_columns is None or len(self.orientation_columns) != 4:
            raise InputError(f"{source}: an orientation needs its four column names")
        shape = () if q is None else np.shape(q)
        if q is None or shape != (self.n, 4):
            raise InputError(f"{source}: expected {self.n} quaternions, got shape {shape}")
        if not np.all(np.isfinite(q)):
            raise InputError(f"{source}: non-finite quaternion values")
        norms = np.linalg.norm(q, axis=1)
        if np.max(np.abs(norms - 1.0)) > 1e-6:
            raise InputError(f"{source}: quaternions are not unit")

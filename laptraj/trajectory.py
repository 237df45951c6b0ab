"""The trajectory value: sampled points, column names and an optional time column."""

from __future__ import annotations

import dataclasses

import numpy as np

from laptraj.errors import InputError

TIME_COLUMNS = ("t", "time")


@dataclasses.dataclass(frozen=True)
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
    """

    columns: tuple[str, ...]
    points: np.ndarray
    times: np.ndarray | None = None

    @property
    def time_column(self) -> str | None:
        """Name of the time column, or None."""
        for name in self.columns:
            if name in TIME_COLUMNS:
                return name
        return None

    @property
    def coordinate_columns(self) -> tuple[str, ...]:
        """Names of the coordinate columns, in file order."""
        time = self.time_column
        return tuple(c for c in self.columns if c != time)

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.points)

    @property
    def d(self) -> int:
        """Number of coordinates."""
        return self.points.shape[1]

    def with_points(self, points: np.ndarray) -> Trajectory:
        """The same columns and times with new coordinates."""
        return dataclasses.replace(self, points=np.asarray(points, dtype=float))

    def table(self) -> np.ndarray:
        """All columns as one ``(n, len(columns))`` array, in file order."""
        time = self.time_column
        if time is None:
            return self.points
        out = np.empty((self.n, len(self.columns)))
        j = self.columns.index(time)
        out[:, j] = self.times
        out[:, [i for i in range(len(self.columns)) if i != j]] = self.points
        return out

    @classmethod
    def from_table(cls, columns, table, source: str = "input") -> Trajectory:
        """Split a table into time and coordinates and validate it."""
        columns = tuple(columns)
        table = np.asarray(table, dtype=float)
        time_names = [c for c in columns if c in TIME_COLUMNS]
        if len(time_names) > 1:
            raise InputError(f"{source}: more than one time column ({', '.join(time_names)})")
        if time_names:
            j = columns.index(time_names[0])
            times = table[:, j].copy()
            points = np.delete(table, j, axis=1)
        else:
            times, points = None, table
        trajectory = cls(columns, np.ascontiguousarray(points), times)
        trajectory.validate(source)
        return trajectory

    def validate(self, source: str = "input") -> None:
        """Check names, shape, finiteness and time order; raise InputError."""
        if len(set(self.columns)) != len(self.columns):
            seen = [c for c in self.columns if self.columns.count(c) > 1][0]
            raise InputError(f"{source}: column {seen!r} appears more than once")
        if self.points.ndim != 2 or self.points.shape[1] < 1:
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

"""Time parameterization of pose trajectories: orientations follow the path's timing.

The positions are timed by :func:`laptraj.retime.retime`'s methods (quintic
or toppra). The orientations are a C2 rotation spline
(:class:`scipy.spatial.transform.RotationSpline`, cubic in the rotation
vector) through the input orientations at the times the timed positions
pass the samples, so they follow the path's timing. Angular velocity and
acceleration limits ``wmax`` (rad/s) and ``alphamax`` (rad/s^2) bound the
norms ``|omega|`` and ``|alpha|`` (world frame); together with the position
limits they are enforced by a uniform time stretch of the motion (stretching
time by ``r`` divides velocities by ``r`` and accelerations by ``r^2``) and
verified on the written samples. With toppra, the motion is time-optimal
under the position limits; when an angular limit binds, the stretch keeps it
valid but not time-optimal.

The angular velocity at the two ends is the spline's (not zero, whatever the
``boundary`` of the positions).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from laptraj.errors import InputError, SolverError

#: The angular rate columns of a timed pose output (world frame).
ANGULAR_COLUMNS = ("wx", "wy", "wz", "alphax", "alphay", "alphaz")

#: Spline evaluations per knot interval when searching the angular peaks.
PROBES_PER_INTERVAL = 8
#: Relative excess over a limit tolerated on the output (as for positions).
TOLERANCE = 0.01


@dataclasses.dataclass(frozen=True, eq=False)
class TimedPose:
    """A timed position trajectory plus its orientations.

    Attributes
    ----------
    timed : TimedTrajectory
        Times, positions, velocities and accelerations.
    orientations : ndarray, shape (m, 4)
        Unit quaternions (x, y, z, w), sign-continuous.
    angular_velocities, angular_accelerations : ndarray, shape (m, 3)
        World-frame angular velocity (rad/s) and acceleration (rad/s^2).
    """

    timed: Any
    orientations: np.ndarray
    angular_velocities: np.ndarray
    angular_accelerations: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return self.timed.t

    @property
    def positions(self) -> np.ndarray:
        return self.timed.positions

    @property
    def velocities(self) -> np.ndarray:
        return self.timed.velocities

    @property
    def accelerations(self) -> np.ndarray:
        return self.timed.accelerations

    @property
    def duration(self) -> float:
        return self.timed.duration

    def columns(self, names: Sequence[str], orientation_columns: Sequence[str] = (
            "qx", "qy", "qz", "qw"), scalar_first: bool = False) -> tuple[list[str], np.ndarray]:
        """The output table: ``t``, positions, the quaternion (in the file's
        columns and convention), ``v_*``, ``a_*``, then ``wx, wy, wz``
        (angular velocity) and ``alphax, alphay, alphaz`` (angular acceleration)."""
        header, table = self.timed.columns(names)
        d = len(names)
        qnames = list(orientation_columns)
        q = self.orientations
        if scalar_first:
            qnames, q = qnames[3:] + qnames[:3], np.roll(q, 1, axis=1)
        extra = list(ANGULAR_COLUMNS)
        header = [*header[:1 + d], *qnames, *header[1 + d:], *extra]
        repeated = sorted({h for h in header if header.count(h) > 1})
        if repeated:
            raise InputError(f"output column names would repeat: {', '.join(repeated)}")
        table = np.column_stack([table[:, :1 + d], q, table[:, 1 + d:],
                                 self.angular_velocities, self.angular_accelerations])
        return header, table


def _positive_or_none(value, name: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, (list, tuple)):
        if len(value) != 1:
            raise InputError(f"`{name}` takes one value (a limit on the norm), got {len(value)}")
        value = value[0]
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"`{name}` must be positive and finite, got {value:g}")
    return value


def retime_pose(points, orientations, times=None, *, method: str = "quintic",
                duration: float | None = None, dt: float = 0.01, vmax=None, amax=None,
                at_knots: bool = False, boundary: str = "rest", wmax=None,
                alphamax=None) -> TimedPose:
    """Time a pose path: positions by ``method``, orientations by a rotation spline.

    Parameters are those of :func:`laptraj.retime.retime`, plus:

    orientations : array-like, shape (n, 4)
        Unit quaternions (x, y, z, w) of the samples.
    wmax, alphamax : float, optional
        Limits on ``|omega|`` (rad/s) and ``|alpha|`` (rad/s^2).

    Raises
    ------
    InputError, SolverError
        As :func:`~laptraj.retime.retime`; also when consecutive samples share
        a position but not an orientation and the timing has no time column
        (a rotation in place gets no time).
    """
    from scipy.spatial.transform import Rotation, RotationSpline

    from laptraj import orientation as ori
    from laptraj.retime import (
        BOUNDARIES,
        _motion,
        _sample,
        _validated_path,
        _validated_settings,
        limits,
    )

    points, times = _validated_path(points, times)
    method, duration, dt = _validated_settings(method, duration, dt, at_knots)
    if boundary not in BOUNDARIES:
        raise InputError(f"unknown boundary {boundary!r}; expected one of: {', '.join(BOUNDARIES)}")
    q = ori.make_continuous(np.asarray(orientations, dtype=float))
    if q.shape != (len(points), 4):
        raise InputError(f"expected {len(points)} orientations, got shape {q.shape}")
    wmax = _positive_or_none(wmax, "wmax")
    alphamax = _positive_or_none(alphamax, "alphamax")
    dof = points.shape[1]
    vmax = limits.parse_limits(vmax, dof, "vmax")
    amax = limits.parse_limits(amax, dof, "amax")
    motion = _motion(points, times, method, duration, vmax, amax, boundary)
    kept = _knot_samples(points, q, times, method, len(motion.nominal_knots))
    spline = RotationSpline(motion.nominal_knots, Rotation.from_quat(q[kept]))

    def angular_peaks(m) -> tuple[float, float]:
        knots = m.nominal_knots
        fine = np.linspace(0.0, 1.0, PROBES_PER_INTERVAL + 1)[:-1]
        nominal = np.r_[(knots[:-1, None] + np.diff(knots)[:, None] * fine).ravel(), knots[-1]]
        return (float(np.linalg.norm(spline(nominal, 1), axis=1).max()) / m.stretch,
                float(np.linalg.norm(spline(nominal, 2), axis=1).max()) / m.stretch**2)

    motion = _stretch_for(motion, angular_peaks(motion), wmax, alphamax)
    for attempt in range(2):
        timed = _sample(motion, dt, at_knots)
        pose = _with_orientations(timed, motion, spline)
        w = float(np.linalg.norm(pose.angular_velocities, axis=1).max())
        a = float(np.linalg.norm(pose.angular_accelerations, axis=1).max())
        peaks = limits.peak_rates(timed.velocities, timed.accelerations)
        stretched = limits.repair(motion, vmax, amax, method, peaks=peaks)
        stretched = _stretch_for(stretched, (w * motion.stretch / stretched.stretch,
                                             a * (motion.stretch / stretched.stretch) ** 2),
                                 wmax, alphamax)
        if stretched is motion:
            return pose
        if attempt == 1:
            break
        motion = stretched
    raise SolverError("the timed pose trajectory could not be brought within the angular "
                      "limits")


def _stretch_for(motion, peaks: tuple[float, float], wmax, alphamax):
    """``motion`` stretched so the angular peaks meet the limits (itself if within)."""
    w, a = peaks
    factors = [1.0]
    if wmax is not None and w > wmax * (1 + TOLERANCE):
        factors.append(w / wmax)
    if alphamax is not None and a > alphamax * (1 + TOLERANCE):
        factors.append(math.sqrt(a / alphamax))
    factor = max(factors)
    return motion if factor == 1.0 else motion.stretched(factor * (1 + 1e-9))


def _knot_samples(points, q, times, method, count) -> np.ndarray:
    """The samples the motion's knots pass, in order."""
    from laptraj import orientation as ori
    from laptraj.retime.limits import distinct_samples

    n = len(points)
    if count == n:
        return np.arange(n)
    kept = distinct_samples(points)
    if len(kept) != count:
        raise SolverError(f"the {method} timing passes {count} knots for {len(kept)} distinct "
                          "samples")
    dropped = np.setdiff1d(np.arange(n), kept)
    if dropped.size:
        # a dropped sample repeats the kept one before it (or the last one)
        owner = kept[np.clip(np.searchsorted(kept, dropped) - 1, 0, None)]
        turn = ori.angle_between(q[dropped], q[owner])
        bad = np.flatnonzero(turn > 1e-9)
        if bad.size:
            i = int(dropped[bad[0]])
            raise InputError(
                f"sample {i} repeats the position of sample {int(owner[bad[0]])} with another "
                "orientation: a rotation in place gets no time from the positions; give a "
                "time column (t) to retime it")
    return kept


def _with_orientations(timed, motion, spline) -> TimedPose:
    from laptraj import orientation as ori

    nominal = motion.start + (np.asarray(timed.t) - motion.start) / motion.stretch
    nominal = np.clip(nominal, motion.nominal_knots[0], motion.nominal_knots[-1])
    rotations = spline(nominal)
    # RotationSpline's rates are in the body frame; R turns them into the world frame.
    w = rotations.apply(spline(nominal, 1)) / motion.stretch
    a = rotations.apply(spline(nominal, 2)) / motion.stretch**2
    q = ori.make_continuous(rotations.as_quat())
    return TimedPose(timed, q, w, a)


def angular_figures(pose: TimedPose, wmax, alphamax) -> dict:
    """Peak angular velocity and acceleration norms on the output, and their
    ratios to the limits (``None`` without one)."""
    w = float(np.linalg.norm(pose.angular_velocities, axis=1).max())
    a = float(np.linalg.norm(pose.angular_accelerations, axis=1).max())
    return {"peak_angular_velocity": w, "peak_angular_acceleration": a,
            "angular_velocity_ratio": None if wmax is None else w / wmax,
            "angular_acceleration_ratio": None if alphamax is None else a / alphamax}

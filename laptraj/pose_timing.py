"""Time parameterization of pose trajectories: orientations follow the path's timing.

The positions are timed by :func:`laptraj.retime.retime`'s methods (quintic
or toppra); the orientations are a C2 rotation spline
(:class:`scipy.spatial.transform.RotationSpline`, cubic in the rotation
vector) through the input orientations, so they follow the path's timing.
Angular velocity and acceleration limits ``wmax`` (rad/s) and ``alphamax``
(rad/s^2) bound the norms ``|omega|`` and ``|alpha|`` (world frame), and are
verified on the written samples like the position limits.

``quintic``
    The spline is in time, through the orientations at the times the timed
    positions pass the samples. Limits are met by a uniform time stretch
    (stretching time by ``r`` divides velocities by ``r`` and accelerations
    by ``r^2``), as the position limits are.
``toppra``
    The spline is in toppra's path parameter ``s`` (arc length), so the
    orientation is a function ``R(s)`` of the place on the path, and
    ``omega = R omega_s(s) sd``, ``alpha = R (omega_ss(s) sd^2 + omega_s(s)
    sdd)`` with ``omega_s``, ``omega_ss`` the spline's body-frame rates in
    ``s``. Both limits are constraints of the toppra problem
    (:class:`AngularLimits`), so the motion is time-optimal under the
    position and angular limits together: ``|omega| <= wmax`` is the bound
    ``sd^2 <= wmax^2 / |omega_s|^2``, and ``|alpha| <= alphamax``, a disc in
    the plane of ``omega_s`` and ``omega_ss``, is the regular
    ``ANGULAR_POLYGON``-gon inscribed in it (at most ``1 - cos(pi / 32)``,
    0.5%, below the limit). toppra's grid is denser where the rotation
    spline bends fast (its third derivative, as for the positions' spline),
    and where the solution still exceeds an angular limit between
    gridpoints, toppra runs again on a finer grid there, as for the
    position limits; a uniform stretch (with a warning) is only the last
    resort if the written samples still exceed a limit by more than 1%.

With ``quintic`` the angular velocity at the two ends is the spline's (not
zero, whatever the ``boundary`` of the positions); with ``toppra`` it is
the spline's rate times the path velocity, so zero where the motion starts
or ends at rest.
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
#: Sides of the polygon inscribed in the angular acceleration disc (toppra).
ANGULAR_POLYGON = 32
#: toppra's own stand-in for an unbounded squared path velocity.
UNBOUNDED = 1e16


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
    if method == "toppra":
        return _retime_toppra(points, q, times, dt, vmax, amax, at_knots, boundary, wmax,
                              alphamax)
    motion = _motion(points, times, method, duration, vmax, amax, boundary)
    kept = _knot_samples(points, q, times, method, len(motion.nominal_knots))
    spline = RotationSpline(motion.nominal_knots, Rotation.from_quat(q[kept]))
    motion = _stretch_for(motion, _angular_peaks(spline, motion), wmax, alphamax)
    return _sample_within(motion, spline, dt, at_knots, method, (vmax, amax, wmax, alphamax))


def _angular_peaks(spline, m) -> tuple[float, float]:
    """The peak angular velocity and acceleration of ``spline`` timed by the motion ``m``."""
    knots = m.nominal_knots
    fine = np.linspace(0.0, 1.0, PROBES_PER_INTERVAL + 1)[:-1]
    nominal = np.r_[(knots[:-1, None] + np.diff(knots)[:, None] * fine).ravel(), knots[-1]]
    return (float(np.linalg.norm(spline(nominal, 1), axis=1).max()) / m.stretch,
            float(np.linalg.norm(spline(nominal, 2), axis=1).max()) / m.stretch**2)


def _sample_within(motion, spline, dt, at_knots, method, bounds) -> TimedPose:
    """Sample the pose, stretched once more if the samples exceed a limit.

    ``bounds``: ``(vmax, amax, wmax, alphamax)``.
    """
    from laptraj.retime import _sample, limits

    vmax, amax, wmax, alphamax = bounds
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


def _retime_toppra(points, q, times, dt, vmax, amax, at_knots, boundary, wmax,
                   alphamax) -> TimedPose:
    """toppra with the angular limits among its constraints (see the module docstring)."""
    import warnings

    from scipy.spatial.transform import Rotation

    from laptraj.retime import _motion, _sample, limits

    kept = _knot_samples(points, q, times, "toppra", len(limits.distinct_samples(points)))
    lengths = limits.arc_lengths(points[kept])
    angular = AngularLimits(lengths / lengths[-1], Rotation.from_quat(q[kept]), wmax, alphamax)
    motion = _motion(points, times, "toppra", None, vmax, amax, boundary,
                     path_limits=(angular,) if angular.active else ())
    for attempt in range(2):
        timed = _sample(motion, dt, at_knots)
        pose = angular.pose(timed, motion)
        w, a = _peak_norms(pose)
        peaks = limits.peak_rates(timed.velocities, timed.accelerations)
        repaired = limits.repair(motion, vmax, amax, "toppra", peaks=peaks)
        ratio = motion.stretch / repaired.stretch
        stretched = _stretch_for(repaired, (w * ratio, a * ratio**2), wmax, alphamax)
        if stretched is motion:
            return pose
        if attempt == 1:
            break
        if stretched is not repaired:  # the positions' repair warns for itself
            factor = stretched.stretch / motion.stretch
            warnings.warn(
                f"the toppra pose trajectory exceeded `wmax`/`alphamax` on the written samples; "
                f"stretched its time uniformly by {100 * (factor - 1):.1f}% (duration "
                f"{motion.duration:.6g} s -> {stretched.duration:.6g} s)",
                limits.LimitRepairWarning, stacklevel=4)
        motion = stretched
    raise SolverError("the timed pose trajectory could not be brought within the angular "
                      "limits")


def _peak_norms(pose: TimedPose) -> tuple[float, float]:
    """Largest ``|omega|`` and ``|alpha|`` on the samples."""
    return (float(np.linalg.norm(pose.angular_velocities, axis=1).max()),
            float(np.linalg.norm(pose.angular_accelerations, axis=1).max()))


class AngularLimits:
    """The orientation along toppra's path, and limits on its angular rates.

    A :class:`laptraj.retime.toppra_.PathLimit`: the orientation is the
    rotation spline ``R(s)`` through the samples' orientations at their path
    parameters (arc length over length), and the limits ``|omega| <= wmax``
    and ``|alpha| <= alphamax`` become toppra constraints on the squared path
    velocity ``x = sd^2`` and the path acceleration ``u = sdd``.

    Parameters
    ----------
    path_params : ndarray, shape (k,)
        The distinct samples' path parameters, from 0 to 1.
    rotations : scipy.spatial.transform.Rotation, length k
        Their orientations.
    wmax, alphamax : float or None
        Limits in rad/s and rad/s^2.
    """

    #: How toppra's messages name these limits.
    label = "`wmax`/`alphamax`"

    def __init__(self, path_params, rotations, wmax, alphamax) -> None:
        from scipy.spatial.transform import RotationSpline

        self.path_params = np.asarray(path_params, dtype=float)
        self.spline = RotationSpline(self.path_params, rotations)
        self.wmax, self.alphamax = wmax, alphamax
        self.turn = float(np.sum(np.linalg.norm(
            (rotations[:-1].inv() * rotations[1:]).as_rotvec(), axis=1)))

    @property
    def active(self) -> bool:
        """Whether there is a limit to enforce."""
        return self.wmax is not None or self.alphamax is not None

    def rates(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame ``omega_s`` and ``omega_ss`` at path parameters ``s``, each (m, 3)."""
        s = np.asarray(s, dtype=float)
        return self.spline(s, 1), self.spline(s, 2)

    def time_scale(self, path_params) -> float:
        """The duration the angular limits alone ask of the path's total turn (seconds)."""
        scales = [0.0]
        if self.wmax is not None:
            scales.append(self.turn / self.wmax)
        if self.alphamax is not None:
            scales.append(math.sqrt(self.turn / self.alphamax))
        return max(scales)

    def _solver_limits(self, time_unit: float) -> tuple[float | None, float | None]:
        w = None if self.wmax is None else self.wmax * time_unit
        a = None if self.alphamax is None else self.alphamax * time_unit**2
        return w, a

    def constraints(self, problem) -> list:
        """The toppra constraint of both limits, in the problem's units."""
        return [_angular_constraint(self, *self._solver_limits(problem.time_unit))]

    def stage_ratios(self, problem, grid, speeds) -> np.ndarray:
        """Peak ``|omega| / wmax`` and ``|alpha| / alphamax`` per grid stage, shape (N - 1,).

        As for the positions (``toppra_._stage_peaks``): ``u`` is constant and
        ``x`` linear in ``s`` in a stage, so both ends and the middle are
        evaluated directly; ``alpha`` on both sides of each gridpoint.
        """
        wlim, alim = self._solver_limits(problem.time_unit)
        x = speeds**2
        u = (0.5 * np.diff(x) / np.diff(grid))[:, None]
        n = len(grid)
        w_s, w_ss = self.rates(np.r_[grid, 0.5 * (grid[:-1] + grid[1:])])
        x_mid = 0.5 * (x[:-1] + x[1:])
        ratios = np.zeros(n - 1)
        if wlim is not None:
            norms = np.linalg.norm(w_s, axis=1)
            speed = norms[:n] * speeds
            peak = np.maximum(np.maximum(speed[:-1], speed[1:]), norms[n:] * np.sqrt(x_mid))
            ratios = np.maximum(ratios, peak / wlim)
        if alim is not None:
            peak = np.maximum.reduce([
                np.linalg.norm(w_ss[:n - 1] * x[:-1, None] + w_s[:n - 1] * u, axis=1),
                np.linalg.norm(w_ss[1:n] * x[1:, None] + w_s[1:n] * u, axis=1),
                np.linalg.norm(w_ss[n:] * x_mid[:, None] + w_s[n:] * u, axis=1),
            ])
            ratios = np.maximum(ratios, peak / alim)
        return ratios

    def bulge_rates(self, problem) -> np.ndarray:
        """Third derivative in ``s`` of the spline's rotation vector over
        ``alphamax``, per sample interval, shape (k - 1,): as for a position,
        it drives how far ``|alpha|`` rises between gridpoints."""
        _, alim = self._solver_limits(problem.time_unit)
        if alim is None:
            return np.zeros(len(self.path_params) - 1)
        cubic = self.spline.interpolator.c[0]  # (k - 1, 3), per unit s**3
        return np.linalg.norm(6 * cubic, axis=1) / alim

    def pose(self, timed, motion) -> TimedPose:
        """The orientations and angular rates of a toppra motion's samples."""
        from laptraj import orientation as ori

        nominal = motion.start + (np.asarray(timed.t) - motion.start) / motion.stretch
        nominal = np.clip(nominal, motion.nominal_breaks[0], motion.nominal_breaks[-1])
        s, sd, sdd = motion.path_state(nominal)
        sd, sdd = sd / motion.stretch, sdd / motion.stretch**2
        s = np.clip(s, self.path_params[0], self.path_params[-1])
        rotations = self.spline(s)
        w_s, w_ss = self.rates(s)
        w = rotations.apply(w_s * sd[:, None])
        a = rotations.apply(w_ss * (sd**2)[:, None] + w_s * sdd[:, None])
        return TimedPose(timed, ori.make_continuous(rotations.as_quat()), w, a)


def _angular_constraint(limits: AngularLimits, wlim: float | None, alim: float | None):
    """A toppra canonical linear constraint for ``|omega| <= wlim``, ``|alpha| <= alim``.

    ``alpha = omega_s u + omega_ss x`` lies in the plane of ``omega_s`` and
    ``omega_ss``: in an orthonormal basis of it (``e1`` along ``omega_s``) it
    is ``v = a u + b x`` with ``a = (|omega_s|, 0)`` and ``b = (e1 . omega_ss,
    |e1 x omega_ss|)``, and ``|v| <= alim`` is approximated from inside by
    the regular polygon ``(cos phi_k, sin phi_k) . v <= alim cos(pi / m)``,
    the same matrix at every gridpoint.
    """
    import toppra.constraint
    from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

    class AngularRateConstraint(toppra.constraint.LinearConstraint):
        def __init__(self) -> None:
            super().__init__()
            self.identical = True
            self.set_discretization_type(toppra.constraint.DiscretizationType.Interpolation)

        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            w_s, w_ss = limits.rates(gridpoints)
            norms = np.linalg.norm(w_s, axis=1)
            xbound = None
            if wlim is not None:
                with np.errstate(divide="ignore"):
                    upper = np.minimum(np.where(norms > 0, wlim**2 / norms**2, UNBOUNDED),
                                       UNBOUNDED)
                xbound = np.column_stack((np.zeros(len(gridpoints)), upper))
            if alim is None:
                return None, None, None, None, None, None, xbound
            e1 = np.where(norms[:, None] > 0, w_s / np.where(norms > 0, norms, 1.0)[:, None],
                          0.0)
            a = np.column_stack((norms, np.zeros(len(norms))))
            along = np.einsum("ij,ij->i", e1, w_ss)
            across = np.where(norms > 0, np.linalg.norm(np.cross(e1, w_ss), axis=1),
                              np.linalg.norm(w_ss, axis=1))
            b = np.column_stack((along, across))
            phi = 2 * np.pi * np.arange(ANGULAR_POLYGON) / ANGULAR_POLYGON
            F = np.column_stack((np.cos(phi), np.sin(phi)))
            g = np.full(ANGULAR_POLYGON, alim * np.cos(np.pi / ANGULAR_POLYGON))
            # toppra's helper returns its bounds as (xbound, ubound), not in the
            # (ubound, xbound) order of compute_constraint_params: pass none to it
            a, b, c, F, g, *_ = canlinear_colloc_to_interpolate(
                a, b, np.zeros_like(a), F, g, None, None, gridpoints, identical=True)
            return a, b, c, F, g, None, xbound

    return AngularRateConstraint()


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

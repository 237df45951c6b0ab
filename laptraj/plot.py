"""Figures: a reference and edited trajectories overlaid, optionally with timing.

matplotlib is imported inside the functions (it is an optional dependency,
``pip install "laptraj[plot]"``), and figures are drawn on matplotlib's
``Figure`` with the Agg renderer, never through ``pyplot``, so no display
and no global backend state is involved.

Layout of :func:`plot_trajectories`:

- 1 coordinate: the coordinate against the sample index;
- 2 coordinates: one panel, x against y;
- 3 coordinates: three projections (xy, xz, yz);
- more: one panel per coordinate against the sample index.

Spatial panels have equal axes. Targets of the constraints are black dots,
joined by a dotted line to the reference sample they constrain. With
``profile=True``, rows of velocity and acceleration against time follow
(one panel per axis up to 3 axes, else the norms), with the limits as
dashed lines when given.
"""

from __future__ import annotations

import functools
import io
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from laptraj._validate import check_points, check_targets, sample_indices
from laptraj.errors import InputError, LaptrajError

#: Figure formats, chosen by the output file's extension.
FIGURE_FORMATS = ("png", "svg", "pdf")

#: Longest polyline drawn as is; longer ones are thinned to about this many
#: vertices (every k-th sample, endpoints and constrained samples kept).
MAX_DRAWN_POINTS = 20_000

_REFERENCE_STYLE = {"color": "0.6", "linewidth": 3.0, "zorder": 1}
_ORIGINAL_STYLE: dict[str, Any] = {"color": "0.25", "linewidth": 1.0, "linestyle": (0, (4, 2)),
                                   "zorder": 1.5}
_PANEL_INCHES = 4.6
#: Line styles cycled over the results, so that coinciding curves stay visible.
_LINESTYLES = ("-", "--", "-.", ":")


def _require_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise LaptrajError('figures need matplotlib: pip install "laptraj[plot]"') from None


def figure_format(path: str) -> str:
    """The figure format named by a file's extension (``png``, ``svg`` or ``pdf``)."""
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if ext not in FIGURE_FORMATS:
        shown = f"'.{ext}'" if ext else "no extension"
        raise InputError(f"{path}: cannot tell the figure format from {shown} "
                         f"(expected {', '.join('.' + f for f in FIGURE_FORMATS)})")
    return ext


def _plain_text(draw):
    """Draw every label, title and legend entry as plain text, never as mathtext.

    A column named ``$\\foo$`` is valid data; as mathtext it is a parse error
    (and ``$x$`` would silently render as an italic x).
    """

    @functools.wraps(draw)
    def wrapper(*args, **kwargs):
        from matplotlib import rc_context

        with rc_context({"text.parse_math": False}):
            return draw(*args, **kwargs)

    return wrapper


def _draw_extras(ax, system, executed, a, b, axes) -> None:
    """A path panel's constraint shapes, executed prefix and axis labels."""
    if system is not None and a is not None:
        _draw_constraints(ax, system, a, b)
    if executed is not None:
        _draw_executed(ax, executed, a, b)
    ax.set_xlabel("sample" if a is None else axes[a])
    ax.set_ylabel(axes[b])


@_plain_text
def plot_trajectories(
    reference,
    results: Sequence[Any],
    indices=(),
    targets=None,
    *,
    labels: Sequence[str] | None = None,
    reference_label: str = "reference",
    axes: Sequence[str] | None = None,
    title: str | None = None,
    profile: bool = False,
    reference_times=None,
    timings: Sequence[Any] | None = None,
    vmax=None,
    amax=None,
    original=None,
    original_label: str = "input (before align)",
    system=None,
    orientations=None,
    executed=None,
):
    """Draw a reference and results overlaid, with the constraint targets.

    Parameters
    ----------
    reference : array-like, shape (n, d)
        Drawn as a wide grey line underneath.
    results : sequence of array-like, each shape (m_r, d)
        The trajectories to compare (sample counts may differ).
    indices : array-like of int, shape (k,)
        Constrained samples of the reference.
    targets : array-like, shape (k, d), optional
    labels : sequence of str, optional
        Legend entries of the results (default ``result 1``, ...).
    reference_label : str
    axes : sequence of str, length d, optional
        Coordinate names for the axis labels (default ``x0, x1, ...``).
    title : str, optional
    profile : bool
        Add velocity and acceleration over time.
    reference_times : array-like, shape (n,), optional
        Times of the reference, to draw its profile too (finite differences).
    timings : sequence of (t, velocities, accelerations) or None, optional
        One entry per result: ``t`` shape ``(m_r,)``, the others shape
        ``(m_r, d)``; None for an untimed result. Required with ``profile``.
    vmax, amax : float or array-like of shape (d,), optional
        Limits drawn as dashed lines (``+-`` limit) in the profile panels.
    original : array-like, shape (n, d), optional
        The input before alignment, drawn as a thin dark dashed line (so a
        large move by ``align`` shows).
    original_label : str
    system : laptraj.constraints.System, optional
        Draw its obstacles (red), tolerance balls (blue circles), regions
        (green boxes) and bounds (dashed box) in the spatial panels (3-D:
        their projections). When it is ``closed`` the paths are drawn as
        loops, back to their first sample.
    orientations : (array-like, sequence of array-like or None), optional
        Pose trajectories: the reference's unit quaternions ``(n, 4)`` (x, y,
        z, w) and each result's (or None); drawn below the path as the three
        rotation-vector components against the sample index.
    executed : array-like, shape (m, d), optional
        The executed prefix of a hold (replanning), drawn as a thick black
        line over the rest, with its last sample marked.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    InputError
        Mismatched dimensions, or ``profile`` without any timed trajectory.
    """
    _require_matplotlib()
    reference = check_points(reference, "reference", min_samples=1)
    d = reference.shape[1]
    results = [_with_columns(r, d, "results") for r in results]
    axes = [f"x{j}" for j in range(d)] if axes is None else list(axes)
    labels = [f"result {i + 1}" for i in range(len(results))] if labels is None else list(labels)
    if len(labels) != len(results):
        raise InputError(f"Expected {len(results)} labels, got {len(labels)}")
    original = None if original is None else _with_columns(original, d, "`original`")
    idx = sample_indices(indices, len(reference), "constraint")
    tg = None if targets is None or idx.size == 0 else check_targets(targets, idx.size, d)
    executed = None if executed is None else _with_columns(executed, d, "`executed`", 1)
    profiles = _profiles(results, timings, reference, reference_times) if profile else []
    if profile and not any(p is not None for p in profiles):
        raise InputError("a velocity/acceleration profile needs a timed trajectory "
                         "(a t column), but none was given")

    figure, grid, pairs, ncols, path_rows, profile_cols, ncols_all = _layout(
        d, profile, orientations is not None)
    colors = _colors(len(results))
    panels = [figure.add_subplot(grid[0, :] if len(pairs) == 1 else  # one spans the row
                                 grid[k // ncols, k % ncols]) for k in range(len(pairs))]
    for ax, (a, b) in zip(panels, pairs, strict=True):
        if original is not None:
            shown = _thin(len(original), idx)
            ax.plot(_coords(original, a, shown), original[shown, b], label=original_label,
                    **_ORIGINAL_STYLE)
        _draw_path(ax, reference, results, idx, tg, a, b, colors, labels, reference_label,
                   closed=system is not None and system.closed)
        _draw_extras(ax, system, executed, a, b, axes)
    if panels:
        panels[0].legend(loc="best", fontsize="small", framealpha=0.85)
    if orientations is not None:
        _draw_orientations(figure, grid, path_rows, ncols_all, orientations, colors, labels,
                           reference_label)
        path_rows += 1
    if profile:
        _draw_profiles(figure, grid, path_rows, profile_cols, profiles, colors, labels,
                       reference_label, axes, vmax, amax)
    if title:
        # Wrapped at the figure's edges, so a long title is never cut off.
        figure.suptitle(title, wrap=True)
    return figure


def _layout(d: int, profile: bool, orientations: bool):
    """The figure and its grid: ``(figure, grid, pairs, ncols, path_rows,
    profile_cols, ncols_all)``, path panels (``pairs`` of axes, ``ncols`` a
    row) above the orientation row and the two profile rows."""
    from matplotlib.figure import Figure

    pairs = _panels(d)
    ncols = min(len(pairs), 3) if d <= 3 else min(d, 4)
    path_rows = -(-len(pairs) // ncols)
    profile_cols = d if d <= 3 else 1
    ncols_all = max(ncols, profile_cols if profile else 1)
    rows = path_rows + (2 if profile else 0) + (1 if orientations else 0)
    figure = Figure(figsize=(max(6.4, _PANEL_INCHES * ncols_all), 4.2 * rows + 0.6), dpi=100,
                    layout="constrained")
    return figure, figure.add_gridspec(rows, ncols_all), pairs, ncols, path_rows, \
        profile_cols, ncols_all


def _with_columns(value, d: int, name: str, least: int = 0) -> np.ndarray:
    """A drawn trajectory as an ``(m, d)`` float array, ``m >= least``."""
    array = np.asarray(value, dtype=float)
    if array.ndim != 2 or array.shape[1] != d or len(array) < least:
        raise InputError(f"Expected {name} with {d} coordinates, got shape {array.shape}")
    return array


def save_figure(figure, path: str) -> None:
    """Write a figure in the format of ``path``'s extension, atomically."""
    from laptraj.io import write_atomic

    data = figure_bytes(figure, path)
    write_atomic(path, lambda stream: stream.write(data), binary=True)


@_plain_text
def figure_bytes(figure, path: str) -> bytes:
    """The figure rendered in the format of ``path``'s extension, reproducibly."""
    from matplotlib import rc_context

    fmt = figure_format(path)
    buffer = io.BytesIO()
    # Fixed metadata and SVG ids make the files reproducible.
    metadata = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}.get(fmt)
    with rc_context({"svg.hashsalt": "laptraj"}):
        figure.savefig(buffer, format=fmt, dpi=100, metadata=metadata)
    return buffer.getvalue()


# ------------------------------------------------------------- drawing


def rotation_vectors(quaternions) -> np.ndarray:
    """Rotation vectors ``(n, 3)`` of a sign-continuous quaternion path, continuous
    along it (angles in ``[0, 2 pi]``, so a path through a half turn does not jump)."""
    q = np.asarray(quaternions, dtype=float)
    v = q[:, :3]
    s = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 3])
    factor = np.where(s > 0, angle / np.where(s > 0, s, 1.0), 2.0)
    return v * factor[:, None]


def _draw_orientations(figure, grid, row, ncols, orientations, colors, labels, reference_label):
    """One row of three panels: the rotation-vector components against the sample index."""
    reference, results = orientations
    reference_rv = rotation_vectors(reference)
    result_rvs = [None if q is None else rotation_vectors(q) for q in results]
    cells = [grid[row, j] for j in range(3)] if ncols >= 3 else \
        [grid[row, :]] * 3
    shared = ncols < 3
    ax = None
    for j, name in enumerate(("rx", "ry", "rz")):
        if not shared or j == 0:
            ax = figure.add_subplot(cells[j])
        assert ax is not None
        label = f"{reference_label}" if j == 0 or not shared else None
        ax.plot(np.arange(len(reference_rv)), reference_rv[:, j], label=label,
                **_REFERENCE_STYLE)
        for k, rv in enumerate(result_rvs):
            if rv is None:
                continue
            style = _LINESTYLES[(k + j) % len(_LINESTYLES)] if shared else \
                _LINESTYLES[k % len(_LINESTYLES)]
            ax.plot(np.arange(len(rv)), rv[:, j], color=colors[k], linestyle=style,
                    linewidth=1.2, label=labels[k] if j == 0 or not shared else None)
        ax.set_xlabel("sample")
        ax.set_ylabel("rotation vector [rad]" if shared else f"{name} [rad]")
    if shared and ax is not None:
        ax.set_title("rotation vector rx, ry, rz", fontsize="small")


def _draw_executed(ax, executed: np.ndarray, a: int | None, b: int) -> None:
    """The executed prefix of a hold: thick black, its last sample (the robot) marked."""
    rows = _thin(len(executed), np.array([len(executed) - 1]))
    ax.plot(_coords(executed, a, rows), executed[rows, b], color="black", linewidth=3.2,
            alpha=0.75, solid_capstyle="round", label="executed", zorder=5)
    last = len(executed) - 1
    x = float(last) if a is None else executed[last, a]
    ax.scatter([x], [executed[last, b]], s=70, marker="D", color="black", zorder=6)


def _draw_constraints(ax, system, a: int, b: int) -> None:
    """Obstacles, tolerance balls, regions and bounds projected on the (a, b) plane."""
    from matplotlib.patches import Circle, Rectangle

    def box(lo, hi, **style):
        return Rectangle((lo[a], lo[b]), hi[a] - lo[a], hi[b] - lo[b], **style)

    data = ax.dataLim.frozen()  # the paths and targets, drawn before
    room = _room(data)

    def disc(center, radius, **style):
        return _disc(Circle, (center[a], center[b]), radius, room, style)

    first = True
    for ob in system.obstacles:
        style = {"facecolor": (0.85, 0.2, 0.2, 0.35), "edgecolor": (0.6, 0.0, 0.0),
                 "linewidth": 1.0, "zorder": 1, "label": "obstacles" if first else None}
        patch = (disc(ob.center, ob.radius, **style)
                 if ob.shape == "sphere" else box(ob.lo, ob.hi, **style))
        if patch is not None:
            ax.add_patch(patch)
            first = False
    labelled = False
    for ball in system.balls:
        patch = disc(ball.center, ball.radius, fill=False, edgecolor="tab:blue",
                     linewidth=1.0, zorder=3, label=None if labelled else "tolerances")
        if patch is not None:
            ax.add_patch(patch)
            labelled = True
    for k, region in enumerate(system.regions):
        ax.add_patch(box(region.lo, region.hi, facecolor=(0.2, 0.7, 0.3, 0.25),
                         edgecolor="tab:green", linewidth=1.0, zorder=1,
                         label="regions" if k == 0 else None))
    if system.bounds is not None:
        ax.add_patch(box(system.bounds.lo, system.bounds.hi, fill=False, edgecolor="0.3",
                         linestyle="--", linewidth=1.0, zorder=1, label="bounds"))
    ax.autoscale_view()
    _frame_data(ax, data)


#: Constraint shapes widen a panel's view by at most this many times the data's extent.
VIEW_REACH = 1.5
#: A circle this many times larger than the widest view is drawn as its part of the view,
#: its boundary there a straight line (off by at most 1/2000 of the view).
HUGE_CIRCLE = 1e3


def _room(data) -> tuple[np.ndarray, np.ndarray] | None:
    """A box around every view :func:`_frame_data` can give (None for no finite data)."""
    lo, hi = np.array([data.x0, data.y0]), np.array([data.x1, data.y1])
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    span = float(np.max(hi - lo)) or max(float(np.max(np.abs(hi))), 1.0)
    reach = 2 * (VIEW_REACH + 1) * span
    return lo - reach, hi + reach


def _disc(circle, center, radius: float, room, style):
    """``circle(center, radius)``, or for a radius :data:`HUGE_CIRCLE` times ``room``'s size
    or more, the disc's part of ``room`` as a polygon (None when it misses ``room``).

    Agg draws a circle in steps along its length in pixels: a radius 1e12 times the view
    took 40 s to draw, one of 1e100 did not finish.
    """
    if room is None or not radius > HUGE_CIRCLE * float(np.max(room[1] - room[0])):
        return circle(center, radius, **style)
    from matplotlib.patches import Polygon

    lo, hi = room
    c = np.asarray(center, dtype=float)
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    toward = (lo + hi) / 2 - c
    length = float(np.hypot(*toward))
    normal = toward / length if length > 0 else np.array([1.0, 0.0])
    side = (corners - c) @ normal - radius  # <= 0: inside the disc's tangent half-plane
    kept = []
    for k in range(4):  # the box cut by the half-plane (Sutherland-Hodgman, one edge)
        p, q, sp, sq = corners[k], corners[(k + 1) % 4], side[k], side[(k + 1) % 4]
        if sp <= 0:
            kept.append(p)
        if (sp < 0 < sq) or (sq < 0 < sp):
            kept.append(p + (q - p) * (sp / (sp - sq)))
    if len(kept) < 3:
        return None
    return Polygon(np.array(kept), closed=True, **style)


def _frame_data(ax, data) -> None:
    """Keep the paths readable when a shape lies far out (an obstacle 1e6 away drew the
    paths as a dot): the view reaches :data:`VIEW_REACH` times the data's extent beyond
    the data at most, and says that shapes go on beyond it."""
    lo, hi = np.array([data.x0, data.y0]), np.array([data.x1, data.y1])
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return
    span = float(np.max(hi - lo)) or max(float(np.max(np.abs(hi))), 1.0)
    room_lo, room_hi = lo - VIEW_REACH * span, hi + VIEW_REACH * span
    shown = ax.viewLim
    view_lo, view_hi = np.array([shown.x0, shown.y0]), np.array([shown.x1, shown.y1])
    if np.all(view_lo >= room_lo) and np.all(view_hi <= room_hi):
        return
    view_lo, view_hi = np.maximum(view_lo, room_lo), np.minimum(view_hi, room_hi)
    # Through the data limits, so an equal aspect still adjusts them.
    ax.dataLim.set_points(np.array([view_lo, view_hi]))
    ax.autoscale_view()
    ax.text(0.01, 0.01, "constraint shapes reach beyond the view", transform=ax.transAxes,
            fontsize="x-small", color="0.35", ha="left", va="bottom")


def _panels(d: int) -> list[tuple[int | None, int]]:
    """(horizontal, vertical) coordinate of each path panel; None is the sample index."""
    if d == 1:
        return [(None, 0)]
    if d == 2:
        return [(0, 1)]
    if d == 3:
        return [(0, 1), (0, 2), (1, 2)]
    return [(None, j) for j in range(d)]


def _colors(count: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(count)]


def _thin(n: int, keep: np.ndarray) -> np.ndarray:
    """Sample numbers to draw of a polyline with ``n`` samples."""
    if n <= MAX_DRAWN_POINTS:
        return np.arange(n)
    step = -(-n // MAX_DRAWN_POINTS)
    return np.unique(np.concatenate([np.arange(0, n, step), keep[keep < n], [n - 1]]))


def _coords(points: np.ndarray, a: int | None, rows: np.ndarray) -> np.ndarray:
    return rows.astype(float) if a is None else points[rows, a]


def _draw_path(ax, reference, results, idx, targets, a, b, colors, labels, reference_label,
               closed=False):
    loop = closed and a is not None  # a loop's closing segment, in the spatial panels

    def drawn(n: int) -> np.ndarray:
        rows = _thin(n, idx)
        return np.append(rows, 0) if loop else rows

    rows = drawn(len(reference))
    ax.plot(_coords(reference, a, rows), reference[rows, b], label=reference_label,
            **_REFERENCE_STYLE)
    for k, (points, color, label) in enumerate(zip(results, colors, labels, strict=True)):
        rows = drawn(len(points))
        ax.plot(_coords(points, a, rows), points[rows, b], color=color, linewidth=1.6,
                linestyle=_LINESTYLES[k % len(_LINESTYLES)], label=label, zorder=2)
    if targets is not None:
        tx = idx.astype(float) if a is None else targets[:, a]
        rx = idx.astype(float) if a is None else reference[idx, a]
        for x0, y0, x1, y1 in zip(rx, reference[idx, b], tx, targets[:, b], strict=True):
            ax.plot([x0, x1], [y0, y1], color="black", linewidth=0.8, linestyle=":", zorder=3)
        ax.scatter(tx, targets[:, b], s=36, color="black", zorder=4, label="targets")
    if a is not None:
        ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.4, alpha=0.5)


def _profiles(results, timings, reference, reference_times):
    """(t, v, a) for the reference then each result, or None where untimed."""
    from laptraj.metrics import derivatives

    out: list[tuple | None] = [None]
    if reference_times is not None:
        t = np.asarray(reference_times, dtype=float)
        out[0] = (t, *derivatives(reference, t))
    timings = list(timings) if timings is not None else [None] * len(results)
    if len(timings) != len(results):
        raise InputError(f"Expected {len(results)} timings, got {len(timings)}")
    for points, timing in zip(results, timings, strict=True):
        if timing is None:
            out.append(None)
            continue
        t, v, acc = timing
        t = np.asarray(t, dtype=float)
        out.append((t, *derivatives(points, t, v, acc)))
    return out


def _limits(value, d: int, name: str) -> np.ndarray | None:
    if value is None:
        return None
    limits = np.broadcast_to(np.asarray(value, dtype=float).ravel(), (d,)) \
        if np.size(value) == 1 else np.asarray(value, dtype=float).ravel()
    if limits.shape != (d,):
        raise InputError(f"`{name}` needs 1 value or {d} (one per axis), got {np.size(value)}")
    return limits


def _draw_profiles(figure, grid, row0, ncols, profiles, colors, labels, reference_label,
                   axes, vmax, amax):
    d = len(axes)
    styles = [(reference_label, _REFERENCE_STYLE)] + [
        (label, {"color": color, "linewidth": 1.3, "zorder": 2,
                 "linestyle": _LINESTYLES[k % len(_LINESTYLES)]})
        for k, (label, color) in enumerate(zip(labels, colors, strict=True))
    ]
    for r, (kind, limit, unit) in enumerate(((1, _limits(vmax, d, "vmax"), "velocity"),
                                             (2, _limits(amax, d, "amax"), "acceleration"))):
        for j in range(ncols):
            ax = figure.add_subplot(grid[row0 + r, j])
            for prof, (label, style) in zip(profiles, styles, strict=True):
                if prof is None:
                    continue
                values = prof[kind]
                y = values[:, j] if d <= 3 else np.linalg.norm(values, axis=1)
                rows = _thin(len(y), np.zeros(0, dtype=np.intp))
                ax.plot(prof[0][rows], y[rows], label=label, **style)
            if limit is not None:
                bound = limit[j] if d <= 3 else float(np.linalg.norm(limit))
                for sign in (1.0, -1.0) if d <= 3 else (1.0,):
                    ax.axhline(sign * bound, color="tab:red", linestyle="--", linewidth=1.0,
                               label="limit" if sign > 0 else None)
            name = axes[j] if d <= 3 else "(norm)"
            ax.set_xlabel("t")
            ax.set_ylabel(f"{unit} {name}")
            ax.grid(True, linewidth=0.4, alpha=0.5)
            if r == 0 and j == 0:
                ax.legend(loc="best", fontsize="small", framealpha=0.85)

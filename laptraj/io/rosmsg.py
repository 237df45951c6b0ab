"""ROS trajectory messages as YAML: ``trajectory_msgs/JointTrajectory`` and MoveIt's
``moveit_msgs/RobotTrajectory`` (a ``joint_trajectory`` inside), as
``ros2 topic echo --once`` (or ``rostopic echo -n 1``) prints them.

``joint_names`` become the columns and ``time_from_start`` (``sec`` +
``nanosec``, or ROS 1's ``secs`` + ``nsecs``) the time column ``t``; a
message whose times are all zero is an untimed path. ``velocities``,
``accelerations`` and ``effort`` are checked and not used: after an edit
they no longer match the path. On output, a retimed result fills
``velocities`` and ``accelerations`` from its timing; otherwise they are
written empty, and a warning says so when the input had them. The header
(stamp, frame) and a RobotTrajectory's ``multi_dof_joint_trajectory`` are
written back as they were read.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from typing import IO, Any

import numpy as np

from laptraj.errors import InputError, LaptrajWarning
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.io.yamlfile import line_of, load_yaml
from laptraj.io.yamltraj import decode, flow_list, number, yaml_name
from laptraj.trajectory import Trajectory

JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
ROBOT_TRAJECTORY = "moveit_msgs/msg/RobotTrajectory"


@dataclasses.dataclass(frozen=True)
class MessageContext:
    """What the writer needs to write a message of the input's kind."""

    kind: str = JOINT_TRAJECTORY
    stamp: tuple[int, int] = (0, 0)
    frame_id: str = ""
    had_derivatives: bool = False
    multi_dof: Any = None
    source: str = ""


def _strip_separators(text: str) -> str:
    """``ros2 topic echo`` ends a message with ``---``: keep the first document only."""
    lines = text.splitlines()
    while lines and lines[-1].strip() in ("", "---", "..."):
        lines.pop()
    return "\n".join(lines) + "\n"


def read(stream: IO[bytes], source: str, options: ReadOptions) -> Loaded:
    """Read a JointTrajectory or RobotTrajectory message from YAML."""
    data = load_yaml(_strip_separators(decode(stream.read(), source)), source)
    trajectory, context = from_message(data, source, options)
    return Loaded(trajectory, "rosmsg", context)


def _mapping(value, where: str, what: str) -> dict:
    if not isinstance(value, dict):
        raise InputError(f"{where}: {what} must be a mapping, got {type(value).__name__}")
    return value


def _stamp(value, where: str, what: str) -> tuple[int, int]:
    value = _mapping(value, where, what)
    sec = value.get("sec", value.get("secs", 0))
    nsec = value.get("nanosec", value.get("nsecs", 0))
    for name, v in (("sec", sec), ("nanosec", nsec)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{where}: {what}.{name} must be an integer, got {v!r}")
    if not 0 <= nsec < 1_000_000_000:
        raise InputError(f"{where}: {what}.nanosec must lie in 0..999999999, got {nsec}")
    return int(sec), int(nsec)


def from_message(data, source: str, options: ReadOptions) -> tuple[Trajectory, MessageContext]:
    """The trajectory and writer context of a loaded message."""
    data, where, kind, multi_dof = _joint_trajectory(data, source)
    unknown = sorted(set(data) - {"header", "joint_names", "points"}, key=str)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r} (expected header, joint_names, "
                         "points)")
    stamp, frame = _header(data, where, source)
    names = data.get("joint_names")
    if not isinstance(names, list) or not names or \
            not all(isinstance(n, str) and n for n in names):
        raise InputError(f"{where}: 'joint_names' must be a non-empty list of names")
    points = data.get("points")
    if not isinstance(points, list) or not points:
        raise InputError(f"{where}: 'points' must be a non-empty list")
    table, times, timed, had_derivatives = _point_table(points, len(names), where, source)
    columns = list(names)
    if timed:
        table, columns = _with_time(table, times, columns, points, where, source)

    def row_source(i: int) -> str:
        point = points[i]
        return line_of(point, source) if getattr(point, "line", 0) else f"{source}: points[{i}]"

    trajectory = Trajectory.from_table(columns, table, source, row_source=row_source,
                                       **options.layout)
    context = MessageContext(kind, stamp, frame, had_derivatives, _plain(multi_dof), source)
    return trajectory, context


def _joint_trajectory(data, source: str):
    """The JointTrajectory mapping (unwrapped from a RobotTrajectory), its location,
    the message kind and the RobotTrajectory's multi-DOF part."""
    where = line_of(data, source)
    data = _mapping(data, where, "the message")
    kind, multi_dof = JOINT_TRAJECTORY, None
    if "joint_trajectory" in data:
        kind = ROBOT_TRAJECTORY
        multi_dof = data.get("multi_dof_joint_trajectory")
        extra = sorted(set(data) - {"joint_trajectory", "multi_dof_joint_trajectory"}, key=str)
        if extra:
            raise InputError(f"{where}: unknown key {extra[0]!r} in a RobotTrajectory")
        data = _mapping(data["joint_trajectory"], where, "'joint_trajectory'")
        where = line_of(data, source)
    return data, where, kind, multi_dof


def _header(data, where: str, source: str) -> tuple[tuple[int, int], str]:
    """The header's stamp and frame id."""
    header = _mapping(data.get("header", {}), where, "'header'")
    stamp = _stamp(header.get("stamp", {}), line_of(header, source) if header else where,
                   "header.stamp")
    frame = header.get("frame_id", "")
    if not isinstance(frame, str):
        raise InputError(f"{where}: header.frame_id must be text, got {frame!r}")
    return stamp, frame


def _point_table(points: list, d: int, where: str, source: str):
    """The positions ``(n, d)``, times, whether timed, and whether derivatives were given."""
    table = np.empty((len(points), d))
    times = np.zeros(len(points))
    timed = False
    had_derivatives = False
    for i, point in enumerate(points):
        at = line_of(point, source) if getattr(point, "line", 0) else where
        point = _mapping(point, at, f"points[{i}]")
        unknown = sorted(set(point) - {"positions", "velocities", "accelerations", "effort",
                                       "time_from_start"}, key=str)
        if unknown:
            raise InputError(f"{at}: points[{i}]: unknown key {unknown[0]!r}")
        positions = point.get("positions")
        if not isinstance(positions, list) or len(positions) != d:
            got = len(positions) if isinstance(positions, list) else type(positions).__name__
            raise InputError(f"{at}: points[{i}]: positions has {got} values, joint_names "
                             f"has {d}")
        for j, value in enumerate(positions):
            table[i, j] = number(value, f"{at}: points[{i}].positions[{j}]")
        if _check_derivatives(point, i, at, d):
            had_derivatives = True
        if "time_from_start" in point:
            sec, nsec = _stamp(point["time_from_start"], at, f"points[{i}].time_from_start")
            times[i] = sec + nsec * 1e-9
            timed = True
    if timed and np.all(times == 0):
        timed = False  # an untimed path
    return table, times, timed, had_derivatives


def _check_derivatives(point: dict, i: int, at: str, d: int) -> bool:
    """Check a point's velocities, accelerations and effort; whether it had derivatives."""
    had_derivatives = False
    for key in ("velocities", "accelerations", "effort"):
        values = point.get(key, [])
        if not isinstance(values, list) or len(values) not in (0, d):
            got = len(values) if isinstance(values, list) else type(values).__name__
            raise InputError(f"{at}: points[{i}]: {key} has {got} values, expected 0 or {d}")
        for j, value in enumerate(values):
            number(value, f"{at}: points[{i}].{key}[{j}]")
        if key != "effort" and values:
            had_derivatives = True
    return had_derivatives


def _with_time(table, times, columns: list, points: list, where: str, source: str):
    """The table and columns with the time column ``t`` first (times checked)."""
    bad = np.flatnonzero(np.diff(times) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        at = line_of(points[i], source) if getattr(points[i], "line", 0) else where
        raise InputError(f"{at}: points[{i}]: time_from_start must increase strictly, got "
                         f"{float(times[i])!r} s after {float(times[i - 1])!r} s")
    if "t" in columns:
        raise InputError(f"{where}: a joint is named 't', which is the time column")
    return np.column_stack([times, table]), ["t", *columns]


def _plain(value):
    """Loaded YAML as plain dicts and lists (for writing back)."""
    return None if value is None else json.loads(json.dumps(value))


def _duration(t: float) -> tuple[int, int]:
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return int(sec), int(nsec)


def _text(value: str) -> str:
    return json.dumps(value)


def write(stream: IO[bytes], output: Output, precision: int | None = None) -> None:
    """Write a JointTrajectory (or RobotTrajectory, if that was read) as YAML."""
    context = output.context if isinstance(output.context, MessageContext) else MessageContext()
    positions = output.positions
    times = output.times
    velocities, accelerations = output.velocities, output.accelerations
    if velocities is None and context.had_derivatives:
        warnings.warn(f"{context.source}: velocities and accelerations are not written: the "
                      "edit changed the path, so the recorded ones no longer match it (add "
                      "the retime stage to fill them)", LaptrajWarning, stacklevel=2)
    robot = context.kind == ROBOT_TRAJECTORY
    pad = "  " if robot else ""
    lines = []
    if robot:
        lines.append("joint_trajectory:")
    sec, nsec = context.stamp
    lines += [f"{pad}header:", f"{pad}  stamp:", f"{pad}    sec: {sec}",
              f"{pad}    nanosec: {nsec}", f"{pad}  frame_id: {_text(context.frame_id)}",
              f"{pad}joint_names:"]
    lines += [f"{pad}- {yaml_name(name)}" for name in output.coordinates]
    lines.append(f"{pad}points:")
    for i in range(len(positions)):
        lines.append(f"{pad}- positions: {flow_list(positions[i], precision)}")
        for key, values in (("velocities", velocities), ("accelerations", accelerations)):
            shown = flow_list(values[i], precision) if values is not None else "[]"
            lines.append(f"{pad}  {key}: {shown}")
        lines.append(f"{pad}  effort: []")
        s, ns = _duration(float(times[i])) if times is not None else (0, 0)
        lines.append(f"{pad}  time_from_start: {{sec: {s}, nanosec: {ns}}}")
    if robot:
        multi = context.multi_dof
        if multi is None:
            multi = {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": ""},
                     "joint_names": [], "points": []}
        lines.append(f"multi_dof_joint_trajectory: {json.dumps(multi)}")
    stream.write(("\n".join(lines) + "\n").encode("utf-8"))


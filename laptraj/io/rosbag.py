"""rosbag2 (SQLite3 or MCAP) and ROS 1 bags through ``rosbags`` (optional extra ``laptraj[ros]``).

One topic is one trajectory (``--topic``; without it, a bag with exactly one
topic of a supported type is used):

* ``trajectory_msgs/msg/JointTrajectory``: one message, read as a ROS
  message YAML file is (:mod:`laptraj.io.rosmsg`);
* ``sensor_msgs/msg/JointState``: a stream, one sample per message, a
  column per joint (the names must not change);
* ``geometry_msgs/msg/PoseStamped``: a stream, columns ``x, y, z, qx, qy,
  qz, qw`` (an orientation trajectory);
* ``nav_msgs/msg/Path``: one message, its poses as for PoseStamped.

Message stamps (the header's, else the bag's receive time) become ``t``,
in seconds from the first one. The output is a new bag of the input's kind
(rosbag2 folder with the same storage, or a ROS 1 ``.bag`` file) with the
same topic, type and frame, written whole or not at all.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import IO, Any

import numpy as np

from laptraj.errors import InputError, LaptrajWarning, OutputError
from laptraj.io.atomic import move_into_place
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.trajectory import Trajectory

JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
SUPPORTED = (JOINT_TRAJECTORY, JOINT_STATE, POSE_STAMPED, PATH)
POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")


@dataclasses.dataclass(frozen=True)
class BagContext:
    """What writing the result back as a bag needs."""

    kind: str  # "rosbag1" or "rosbag2"
    storage: str  # "sqlite3" or "mcap" (rosbag2)
    topic: str
    msgtype: str
    start_ns: int
    frame_id: str
    names: tuple[str, ...]
    source: str
    had_derivatives: bool = False  # recorded velocities (or accelerations) were read


def is_bag_folder(path: str) -> bool:
    """Whether ``path`` is a rosbag2 folder (it holds ``metadata.yaml``)."""
    return os.path.isfile(os.path.join(path, "metadata.yaml"))


def sniff(head: bytes) -> bool:
    """Whether a file starts like a ROS 1 bag, an MCAP file or an SQLite database."""
    return head.startswith((b"#ROSBAG V2.0", b"\x89MCAP0\r\n", b"SQLite format 3\x00"))


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@contextlib.contextmanager
def _bag_path(stream: IO[bytes] | None, source: str, options: ReadOptions):
    """A path to read: the input's own, or a temporary copy of stdin."""
    if options.path is not None:
        yield Path(options.path)
        return
    assert stream is not None
    data = stream.read()
    suffix = ".bag" if data.startswith(b"#ROSBAG") else \
        ".mcap" if data.startswith(b"\x89MCAP") else ".db3"
    with tempfile.TemporaryDirectory(prefix="laptraj-bag-") as folder:
        path = Path(folder, "stdin" + suffix)
        path.write_bytes(data)
        yield path


def _kind(path: Path) -> tuple[str, str]:
    if path.is_dir():
        found = sorted(p.suffix for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
        return "rosbag2", "mcap" if ".mcap" in found else "sqlite3"
    if path.suffix == ".bag":
        return "rosbag1", ""
    return "rosbag2", "mcap" if path.suffix == ".mcap" else "sqlite3"


def read(stream: IO[bytes] | None, source: str, options: ReadOptions) -> Loaded:
    """Read one topic of a bag as a trajectory."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with _bag_path(stream, source, options) as path:
        kind, storage = _kind(path)
        try:
            reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as exc:  # rosbags raises its own error classes
            raise InputError(f"{source}: not a readable bag: {_line(exc)}") from None
        try:
            return _read_topic(reader, source, options, kind, storage)
        finally:
            reader.close()


def _line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _chosen_topic(topics: dict[str, str], chosen: str | None, source: str) -> str:
    """The topic to read: the one chosen (``--topic``), else the only supported one."""
    if chosen is not None:
        if chosen not in topics:
            listed = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
            raise InputError(f"{source}: no topic {chosen!r} (topics: {listed})")
        if topics[chosen] not in SUPPORTED:
            raise InputError(f"{source}: topic {chosen!r} has type {topics[chosen]}, which "
                             f"laptraj does not read (supported: {', '.join(SUPPORTED)})")
        return chosen
    usable = sorted(t for t, m in topics.items() if m in SUPPORTED)
    if len(usable) != 1:
        listed = ", ".join(f"{t} ({topics[t]})" for t in usable) or "none"
        raise InputError(f"{source}: {len(usable)} topics of a supported type ({listed}); "
                         "choose one with --topic")
    return usable[0]


def _read_topic(reader, source: str, options: ReadOptions, kind: str, storage: str) -> Loaded:
    topics = {c.topic: c.msgtype for c in reader.connections}
    topic = _chosen_topic(topics, options.topic, source)
    msgtype = topics[topic]
    connections = [c for c in reader.connections if c.topic == topic]
    messages: list[tuple[int, Any]] = []
    records = reader.messages(connections=connections)
    while True:
        index = len(messages)
        try:
            record = next(records, None)
        except Exception as exc:  # a corrupt record: rosbags' own errors, KeyError, ...
            why = f"it refers to an unknown entry {exc}" if isinstance(exc, KeyError) else \
                _line(exc)
            raise InputError(f"{source}: {topic} message {index}: cannot be read (a damaged "
                             f"record): {why}") from None
        if record is None:
            break
        connection, receive_ns, raw = record
        try:
            messages.append((receive_ns, reader.deserialize(raw, connection.msgtype)))
        except Exception as exc:  # a corrupt message
            raise InputError(f"{source}: {topic} message {index}: cannot be decoded: "
                             f"{_line(exc)}") from None
    if not messages:
        raise InputError(f"{source}: topic {topic!r} has no messages")
    if msgtype in (JOINT_TRAJECTORY, PATH) and len(messages) != 1:
        raise InputError(f"{source}: topic {topic!r} has {len(messages)} {msgtype} messages; "
                         "laptraj edits one trajectory (a bag with one such message)")
    reader_fn = {JOINT_TRAJECTORY: _joint_trajectory, JOINT_STATE: _joint_states,
                 POSE_STAMPED: _poses, PATH: _path}[msgtype]
    columns, table, start_ns, frame = reader_fn(messages, source, topic)
    trajectory = Trajectory.from_table(columns, table, source, **options.layout)
    names = tuple(c for c in columns if c != "t")
    if msgtype == JOINT_TRAJECTORY:
        had = any(len(p.velocities) or len(p.accelerations) for p in messages[0][1].points)
    else:
        had = msgtype == JOINT_STATE and any(len(m.velocity) for _, m in messages)
    context = BagContext(kind, storage, topic, msgtype, start_ns, frame, names, source, had)
    return Loaded(trajectory, "rosbag", context)


def _times(stamps_ns: list[int], source: str, topic: str) -> tuple[np.ndarray, int]:
    start = stamps_ns[0]
    rel = np.array([s - start for s in stamps_ns], dtype=np.int64)
    bad = np.flatnonzero(np.diff(rel) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"{source}: {topic} message {i}: its stamp does not increase "
                         f"({stamps_ns[i]} ns after {stamps_ns[i - 1]} ns)")
    return rel * 1e-9, start


def _joint_states(messages, source: str, topic: str):
    names = list(messages[0][1].name)
    if not names:
        raise InputError(f"{source}: {topic} message 0: the JointState names no joints")
    rows, stamps = [], []
    for i, (receive, msg) in enumerate(messages):
        if list(msg.name) != names:
            raise InputError(f"{source}: {topic} message {i}: joint names {list(msg.name)} "
                             f"differ from message 0's {names}")
        if len(msg.position) != len(names):
            raise InputError(f"{source}: {topic} message {i}: {len(msg.position)} positions "
                             f"for {len(names)} joints")
        rows.append(np.asarray(msg.position, dtype=float))
        stamp = _stamp_ns(msg.header.stamp)
        stamps.append(stamp if stamp else receive)
    t, start = _times(stamps, source, topic)
    return ["t", *names], np.column_stack([t, np.array(rows)]), start, \
        messages[0][1].header.frame_id


def _pose_row(pose) -> list[float]:
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def _poses(messages, source: str, topic: str):
    stamps = [(_stamp_ns(m.header.stamp) or receive) for receive, m in messages]
    t, start = _times(stamps, source, topic)
    table = np.array([_pose_row(m.pose) for _, m in messages], dtype=float)
    return ["t", *POSE_COLUMNS], np.column_stack([t, table]), start, \
        messages[0][1].header.frame_id


def _path(messages, source: str, topic: str):
    msg = messages[0][1]
    if len(msg.poses) < 2:
        raise InputError(f"{source}: {topic} message 0: the Path has {len(msg.poses)} poses")
    table = np.array([_pose_row(p.pose) for p in msg.poses], dtype=float)
    stamps = [_stamp_ns(p.header.stamp) for p in msg.poses]
    if any(stamps):
        t, start = _times(stamps, source, topic)
        return ["t", *POSE_COLUMNS], np.column_stack([t, table]), start, msg.header.frame_id
    return list(POSE_COLUMNS), table, 0, msg.header.frame_id


def _joint_trajectory(messages, source: str, topic: str):
    msg = messages[0][1]
    names = list(msg.joint_names)
    if not names or not len(msg.points):
        raise InputError(f"{source}: {topic} message 0: the JointTrajectory has no joints "
                         "or no points")
    rows, times = [], []
    for i, point in enumerate(msg.points):
        if len(point.positions) != len(names):
            raise InputError(f"{source}: {topic} message 0: points[{i}]: positions has "
                             f"{len(point.positions)} values, joint_names has {len(names)}")
        rows.append(np.asarray(point.positions, dtype=float))
        times.append(_stamp_ns(point.time_from_start))
    table = np.array(rows)
    receive = messages[0][0]
    if any(times):
        t, _ = _times(times, source, topic)
        t = t + times[0] * 1e-9
        return ["t", *names], np.column_stack([t, table]), receive, msg.header.frame_id
    return names, table, receive, msg.header.frame_id


# ------------------------------------------------------------------ writing


def write(stream: IO[bytes], output: Output, precision: int | None = None) -> None:
    """Bags are folders or files written by path: see :func:`write_path`."""
    raise InputError("a bag is written to a path: give -o PATH")


def write_path(path: str, output: Output, precision: int | None = None) -> None:
    """Write a new bag at ``path``, whole or not at all (a bag already there is replaced)."""
    from rosbags.typesys import Stores, get_typestore

    context = output.context
    if not isinstance(context, BagContext):
        raise InputError(f"{path}: a bag is written from a bag input (its topic and type)")
    target = os.path.abspath(path)
    parent = os.path.dirname(target)
    if not os.path.isdir(parent):
        raise OutputError(f"{path}: the folder {parent} does not exist")
    if context.kind == "rosbag2" and os.path.splitext(target)[1] in (".mcap", ".db3"):
        raise InputError(f"{path}: a rosbag2 bag is a folder: give a folder name")
    if context.kind == "rosbag1" and not target.endswith(".bag"):
        raise InputError(f"{path}: a ROS 1 bag is a .bag file: give a name ending in .bag")
    if output.velocities is None and context.had_derivatives:
        warnings.warn(f"{context.source}: {context.topic}: velocities are not written: the edit "
                      "changed the path, so the recorded ones no longer match it (add the "
                      "retime stage to fill them)", LaptrajWarning, stacklevel=2)
    temp = tempfile.mkdtemp(prefix="." + os.path.basename(target) + ".", dir=parent)
    try:
        if context.kind == "rosbag1":
            store = get_typestore(Stores.ROS1_NOETIC)
            built = os.path.join(temp, "bag.bag")
        else:
            store = get_typestore(Stores.ROS2_HUMBLE)
            built = os.path.join(temp, "bag")
        _write_bag(built, store, context, output, precision)
        move_into_place(built, target, os.path.join(temp, "old"))
    finally:
        shutil.rmtree(temp, ignore_errors=True)


def _write_bag(built: str, store, context: BagContext, output: Output,
               precision: int | None) -> None:
    times = output.times
    positions = output.positions
    if precision is not None:
        spec = f".{precision}g"
        positions = np.array([[float(format(v, spec)) for v in row]
                              for row in positions.tolist()]).reshape(positions.shape)
    stamps = [context.start_ns + (round(float(t) * 1e9) if times is not None else i)
              for i, t in enumerate(times if times is not None else range(len(positions)))]
    messages = _messages(store, context, output, positions, stamps)
    if context.kind == "rosbag1":
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(Path(built)) as writer:
            conn = writer.add_connection(context.topic, context.msgtype, typestore=store)
            for stamp, msg in messages:
                writer.write(conn, stamp, store.serialize_ros1(msg, context.msgtype))
        return
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if context.storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(Path(built), version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection(context.topic, context.msgtype, typestore=store)
        for stamp, msg in messages:
            writer.write(conn, stamp, store.serialize_cdr(msg, context.msgtype))


def _time(store, ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                      nanosec=ns % 1_000_000_000)


def _header(store, ns: int, frame: str, seq: int = 0):
    header = store.types["std_msgs/msg/Header"]
    fields = header.__dataclass_fields__
    if "seq" in fields:
        return header(seq=seq, stamp=_time(store, ns), frame_id=frame)
    return header(stamp=_time(store, ns), frame_id=frame)


def _pose(store, row):
    types = store.types
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=row[0], y=row[1], z=row[2]),
        orientation=types["geometry_msgs/msg/Quaternion"](x=row[3], y=row[4], z=row[5],
                                                          w=row[6]))


def _messages(store, context: BagContext, output: Output, positions: np.ndarray,
              stamps: list[int]) -> list[tuple[int, Any]]:
    types = store.types
    empty = np.array([], dtype=np.float64)
    names = list(output.coordinates)
    kind = context.msgtype
    if kind in (POSE_STAMPED, PATH):
        missing = [c for c in POSE_COLUMNS if c not in output.columns]
        if missing:
            raise InputError(f"{context.source}: a {kind} bag needs the columns "
                             f"{', '.join(POSE_COLUMNS)}; the result has no "
                             f"{', '.join(missing)}")
        positions = output.table[:, [output.columns.index(c) for c in POSE_COLUMNS]]
    if kind == JOINT_STATE:
        state = types[JOINT_STATE]
        velocities = output.velocities
        return [(stamp, state(header=_header(store, stamp, context.frame_id, i), name=names,
                              position=np.ascontiguousarray(positions[i]),
                              velocity=np.ascontiguousarray(velocities[i])
                              if velocities is not None else empty, effort=empty))
                for i, stamp in enumerate(stamps)]
    if kind == POSE_STAMPED:
        pose = types[POSE_STAMPED]
        return [(stamp, pose(header=_header(store, stamp, context.frame_id, i),
                             pose=_pose(store, positions[i])))
                for i, stamp in enumerate(stamps)]
    if kind == PATH:
        pose = types[POSE_STAMPED]
        poses = [pose(header=_header(store, stamp, context.frame_id, i),
                      pose=_pose(store, positions[i])) for i, stamp in enumerate(stamps)]
        return [(stamps[0], types[PATH](header=_header(store, stamps[0], context.frame_id),
                                        poses=poses))]
    return [_joint_trajectory_message(store, context, output, positions, names)]


def _joint_trajectory_message(store, context: BagContext, output: Output,
                              positions: np.ndarray, names: list[str]) -> tuple[int, Any]:
    """The one JointTrajectory message of a result, with its receive time."""
    types = store.types
    empty = np.array([], dtype=np.float64)
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    duration = types["builtin_interfaces/msg/Duration"]
    times = output.times
    points = []
    for i in range(len(positions)):
        ns = round(float(times[i]) * 1e9) if times is not None else 0
        vel = output.velocities[i] if output.velocities is not None else empty
        acc = output.accelerations[i] if output.accelerations is not None else empty
        points.append(point(positions=np.ascontiguousarray(positions[i]),
                            velocities=np.ascontiguousarray(vel),
                            accelerations=np.ascontiguousarray(acc), effort=empty,
                            time_from_start=duration(sec=ns // 1_000_000_000,
                                                     nanosec=ns % 1_000_000_000)))
    message = types[JOINT_TRAJECTORY](header=_header(store, context.start_ns, context.frame_id),
                                      joint_names=names, points=points)
    return context.start_ns or 1, message

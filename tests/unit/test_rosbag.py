"""rosbag2 (SQLite3, MCAP) and ROS 1 bags, written by rosbags in the test."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from laptraj import InputError
from laptraj.io import registry
from laptraj.io.registry import Output, ReadOptions

rosbags = pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
START = 1_700_000_000 * 10**9 + 123


def header(store, ns, frame="base"):
    time = store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    kind = store.types["std_msgs/msg/Header"]
    if "seq" in kind.__dataclass_fields__:
        return kind(seq=0, stamp=time, frame_id=frame)
    return kind(stamp=time, frame_id=frame)


def joint_states(store, n=12):
    state = store.types["sensor_msgs/msg/JointState"]
    rng = np.random.default_rng(0)
    positions = np.cumsum(rng.normal(size=(n, 2)), axis=0)
    empty = np.array([], dtype=float)
    return positions, [(START + i * 10**7, state(header=header(store, START + i * 10**7),
                                                 name=["j1", "j2"], position=positions[i],
                                                 velocity=empty, effort=empty))
                       for i in range(n)]


def poses(store, n=10):
    types = store.types
    out, rows = [], []
    for i in range(n):
        angle = 0.1 * i
        row = [i * 0.5, np.sin(i), 0.2, 0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)]
        rows.append(row)
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=row[0], y=row[1], z=row[2]),
            orientation=types["geometry_msgs/msg/Quaternion"](x=row[3], y=row[4], z=row[5],
                                                              w=row[6]))
        out.append((START + i * 10**8, types["geometry_msgs/msg/PoseStamped"](
            header=header(store, START + i * 10**8, "map"), pose=pose)))
    return np.array(rows), out


def write_bag(path, kind, topic, msgtype, messages, extra=()):
    if kind == "rosbag1":
        bag, store, serialize = Writer1(path), ROS1, ROS1.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        bag = Writer(path, version=9, storage_plugin=plugin)
        store, serialize = ROS2, ROS2.serialize_cdr
    with bag as writer:
        for name, type_name, stream in ((topic, msgtype, messages), *extra):
            conn = writer.add_connection(name, type_name, typestore=store)
            for stamp, msg in stream:
                writer.write(conn, stamp, serialize(msg, type_name))


def bag_path(tmp_path, kind, name="in"):
    return tmp_path / (f"{name}.bag" if kind == "rosbag1" else name)


def read(path, topic=None):
    fmt = registry.get("rosbag")
    return fmt.read(None, str(path), ReadOptions(path=str(path), topic=topic))


@pytest.mark.parametrize("kind", ["sqlite3", "mcap", "rosbag1"])
def test_joint_state_stream_round_trip(tmp_path, kind):
    store = ROS1 if kind == "rosbag1" else ROS2
    positions, messages = joint_states(store)
    path = bag_path(tmp_path, kind)
    write_bag(path, kind, "/joint_states", "sensor_msgs/msg/JointState", messages)
    if kind != "rosbag1":
        assert registry.folder_format(str(path)).name == "rosbag"
    loaded = read(path)
    traj = loaded.trajectory
    assert traj.columns == ("t", "j1", "j2")
    np.testing.assert_array_equal(traj.points, positions)
    np.testing.assert_allclose(traj.times, np.arange(12) * 0.01, rtol=0, atol=1e-12)
    moved = traj.with_points(traj.points + 1.0)
    out = bag_path(tmp_path, kind, "out")
    registry.get("rosbag").load_module().write_path(
        str(out), Output.of_trajectory(moved, loaded.context))
    with AnyReader([out], default_typestore=ROS2) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype) == ("/joint_states", "sensor_msgs/msg/JointState")
        got = [(stamp, reader.deserialize(raw, conn.msgtype)) for _, stamp, raw in
               reader.messages()]
    assert [s for s, _ in got] == [s for s, _ in messages]
    np.testing.assert_array_equal(np.array([m.position for _, m in got]), positions + 1.0)
    assert got[0][1].header.frame_id == "base"
    again = read(out)
    np.testing.assert_array_equal(again.trajectory.table(), moved.table())


@pytest.mark.parametrize("kind", ["sqlite3", "mcap"])
def test_pose_stamped_gives_orientation_columns(tmp_path, kind):
    rows, messages = poses(ROS2)
    path = bag_path(tmp_path, kind)
    write_bag(path, kind, "/tool", "geometry_msgs/msg/PoseStamped", messages,
              extra=[("/joint_states", "sensor_msgs/msg/JointState",
                      joint_states(ROS2, 3)[1])])
    with pytest.raises(InputError, match=r"2 topics of a supported type .*choose one with "
                                         r"--topic"):
        read(path)
    loaded = read(path, "/tool")
    traj = loaded.trajectory
    assert traj.columns == ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
    assert traj.orientation_columns == ("qx", "qy", "qz", "qw")
    np.testing.assert_array_equal(traj.points, rows[:, :3])
    np.testing.assert_allclose(traj.orientation, rows[:, 3:], atol=1e-15)
    out = bag_path(tmp_path, kind, "out")
    registry.get("rosbag").load_module().write_path(
        str(out), Output.of_trajectory(traj, loaded.context))
    again = read(out, "/tool").trajectory
    np.testing.assert_allclose(again.table(), traj.table(), rtol=0, atol=1e-15)


@pytest.mark.parametrize("kind", ["sqlite3", "rosbag1"])
def test_bad_bags_are_one_clear_error(tmp_path, kind):
    store = ROS1 if kind == "rosbag1" else ROS2
    path = bag_path(tmp_path, kind)
    string = store.types["std_msgs/msg/String"]
    write_bag(path, kind, "/chatter", "std_msgs/msg/String", [(START, string(data="hi"))])
    with pytest.raises(InputError, match=r"no topic '/arm' \(topics: /chatter "
                                         r"\(std_msgs/msg/String\)\)"):
        read(path, "/arm")
    with pytest.raises(InputError, match=r"topic '/chatter' has type std_msgs/msg/String, "
                                         "which laptraj does not read"):
        read(path, "/chatter")
    with pytest.raises(InputError, match=r"0 topics of a supported type \(none\)"):
        read(path)


def test_a_damaged_message_record_is_one_error(tmp_path):
    """A record naming a connection the bag lacks: a KeyError from rosbags' message
    iteration (and its ReaderError, AssertionError, UnicodeDecodeError on other damage)
    was a traceback; only the decoding of a message was guarded."""
    path = bag_path(tmp_path, "rosbag1")
    _, messages = joint_states(ROS1, 4)
    write_bag(path, "rosbag1", "/joint_states", "sensor_msgs/msg/JointState", messages)
    data = path.read_bytes()
    key = b"op=\x02\t\x00\x00\x00conn="  # the first message's connection
    at = data.index(key) + len(key)
    path.write_bytes(data[:at] + b"\xff\xff\xff\xff" + data[at + 4:])
    with pytest.raises(InputError) as info:
        read(path)
    assert str(info.value) == (f"{path}: /joint_states message 0: cannot be read (a damaged "
                               "record): it refers to an unknown entry 4294967295")


def test_joint_state_names_that_change_name_the_message(tmp_path):
    _, messages = joint_states(ROS2, 4)
    messages[2][1].name[1] = "other"
    path = bag_path(tmp_path, "mcap")
    write_bag(path, "mcap", "/js", "sensor_msgs/msg/JointState", messages)
    with pytest.raises(InputError, match=r"/js message 2: joint names \['j1', 'other'\] differ"):
        read(path)


def test_truncated_bag_and_output_left_untouched_on_error(tmp_path):
    _, messages = joint_states(ROS1, 4)
    path = tmp_path / "in.bag"
    write_bag(path, "rosbag1", "/js", "sensor_msgs/msg/JointState", messages)
    broken = tmp_path / "broken.bag"
    broken.write_bytes(path.read_bytes()[:60])
    with pytest.raises(InputError, match="broken.bag"):
        read(broken)
    loaded = read(path)
    target = tmp_path / "out.bag"
    target.write_bytes(b"keep")
    wrong = Output.of_table(["t", "a"], np.column_stack([np.arange(4.0), np.zeros(4)]), "t",
                            context=loaded.context)
    with pytest.raises(Exception):  # noqa: B017 - the error itself is checked by the CLI test
        registry.get("rosbag").load_module().write_path(str(target), Output(
            wrong.columns, wrong.table, "t", ["a"], context=loaded.context,
            velocities=np.zeros((3, 1))))
    assert target.read_bytes() == b"keep"
    assert sorted(os.listdir(tmp_path)) == ["broken.bag", "in.bag", "out.bag"]


def test_cli_edits_a_bag_into_a_new_bag(tmp_path):
    from click.testing import CliRunner
    from laptraj_cli.main import cli

    positions, messages = joint_states(ROS2, 12)
    path = tmp_path / "rec"
    write_bag(path, "mcap", "/joint_states", "sensor_msgs/msg/JointState", messages)
    moves = tmp_path / "m.yaml"
    moves.write_text("constraints:\n  - {index: 0, offset: [0, 0]}\n"
                     "  - {index: -1, offset: [0.5, 0]}\n")
    out = tmp_path / "edited"
    result = CliRunner().invoke(cli, ["edit", str(path), "-c", str(moves), "--stages",
                                      "laplace", "-o", str(out)])
    assert result.exit_code == 0, result.output
    edited = read(out).trajectory
    assert edited.points[-1, 0] == positions[-1, 0] + 0.5
    result = CliRunner().invoke(cli, ["edit", str(path), "-c", str(moves), "--stages",
                                      "laplace", "-o", "-"])
    assert result.exit_code == 1
    assert "the rosbag format is written to a path: give -o PATH" in result.output
    assert Path(out).is_dir()

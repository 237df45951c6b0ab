"""Golden cases for ROS bags: read, edit, write, read back, compare to a golden dump.

For each supported message type and each storage (rosbag2 SQLite3, rosbag2
MCAP, ROS 1), a bag written by ``rosbags`` in the test is edited with
``laptraj edit BAG -c moves.yaml --stages align,laplace -o OUT``. The output
bag is read back with ``rosbags`` itself (not laptraj's reader) and dumped as
text: the topic and type, every message's receive stamp, header stamp and
frame, and its names and numbers. The dump is the same for every storage
(compared exactly) and matches ``tests/golden/bags/<type>.txt``
(numbers to 1e-9). Reading the output back with laptraj gives the edited
trajectory that ``--output-format csv`` prints, exactly.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from tests.cli.helpers import invoke_in
from tests.cli.test_golden import GOLDEN, same

pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402

from tests.unit.test_rosbag import (  # noqa: E402
    ROS1,
    ROS2,
    START,
    bag_path,
    header,
    joint_states,
    poses,
    read,
    write_bag,
)

KINDS = ("sqlite3", "mcap", "rosbag1")
TOPIC = "/arm"
MOVES = {
    "joint_state": "constraints:\n  - {index: 0, offset: [0.0, 0.0]}\n"
                   "  - {index: 6, offset: [0.5, -0.25]}\n  - {index: -1, offset: [0.0, 1.0]}\n",
    "pose_stamped": "constraints:\n  - {index: 0, offset: [0.0, 0.0, 0.0]}\n"
                    "  - {index: -1, position: [5.0, 1.0, 0.5]}\n",
    "path": "constraints:\n  - {index: 0, position: [0.0, 0.0, 0.2]}\n"
            "  - {index: -1, offset: [1.0, 0.0, 0.0]}\n",
    "joint_trajectory": "constraints:\n  - {index: 0, offset: [0.0, 0.0, 0.0]}\n"
                        "  - {index: 10, offset: [0.1, 0.2, -0.3]}\n"
                        "  - {index: -1, offset: [0.0, 0.0, 0.0]}\n",
}
TYPES = {
    "joint_state": "sensor_msgs/msg/JointState",
    "pose_stamped": "geometry_msgs/msg/PoseStamped",
    "path": "nav_msgs/msg/Path",
    "joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
}


def messages_of(case: str, store):
    types = store.types
    if case == "joint_state":
        return joint_states(store)[1]
    if case == "pose_stamped":
        return poses(store)[1]
    if case == "path":
        stamped = poses(store, 15)[1]
        return [(START, types["nav_msgs/msg/Path"](header=header(store, START, "map"),
                                                   poses=[m for _, m in stamped]))]
    rng = np.random.default_rng(4)
    positions = np.cumsum(rng.normal(size=(21, 3)), axis=0)
    empty = np.array([], dtype=float)
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    duration = types["builtin_interfaces/msg/Duration"]
    points = [point(positions=positions[i], velocities=positions[i] * 0.0 + 1.0,
                    accelerations=empty, effort=empty,
                    time_from_start=duration(sec=i // 20, nanosec=(i % 20) * 50_000_000))
              for i in range(21)]
    return [(START, types["trajectory_msgs/msg/JointTrajectory"](
        header=header(store, START, "base"), joint_names=["shoulder", "elbow", "wrist"],
        points=points))]


def numbers(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def stamp(time) -> str:
    return f"{time.sec}.{time.nanosec:09d}"


def dump_pose(pose) -> str:
    p, q = pose.position, pose.orientation
    return f"position {numbers([p.x, p.y, p.z])} orientation {numbers([q.x, q.y, q.z, q.w])}"


def dump(path) -> str:
    """The bag's one topic as text, read with rosbags (not laptraj)."""
    lines = []
    with AnyReader([path]) as reader:
        (conn,) = reader.connections
        lines.append(f"topic {conn.topic} type {conn.msgtype}")
        for _, received, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            lines.append(f"message received {received} header {stamp(msg.header.stamp)} "
                         f"frame {msg.header.frame_id}")
            if conn.msgtype == TYPES["joint_state"]:
                lines.append(f"  names {list(msg.name)} position {numbers(msg.position)} "
                             f"velocity {numbers(msg.velocity)} effort {numbers(msg.effort)}")
            elif conn.msgtype == TYPES["pose_stamped"]:
                lines.append(f"  {dump_pose(msg.pose)}")
            elif conn.msgtype == TYPES["path"]:
                for pose in msg.poses:
                    lines.append(f"  pose header {stamp(pose.header.stamp)} frame "
                                 f"{pose.header.frame_id} {dump_pose(pose.pose)}")
            else:
                lines.append(f"  joints {list(msg.joint_names)}")
                for p in msg.points:
                    lines.append(f"  point {stamp(p.time_from_start)} positions "
                                 f"{numbers(p.positions)} velocities {numbers(p.velocities)} "
                                 f"accelerations {numbers(p.accelerations)}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("case", sorted(TYPES))
def test_bag_edit_golden(case, tmp_path, request):
    (tmp_path / "moves.yaml").write_text(MOVES[case])
    dumps = {}
    for kind in KINDS:
        store = ROS1 if kind == "rosbag1" else ROS2
        source = bag_path(tmp_path, kind, f"in-{kind}")
        write_bag(source, kind, TOPIC, TYPES[case], messages_of(case, store),
                  extra=[("/chatter", "std_msgs/msg/String",
                          [(START, store.types["std_msgs/msg/String"](data="hi"))])])
        out = bag_path(tmp_path, kind, f"out-{kind}")
        args = ["edit", source.name, "--topic", TOPIC, "-c", "moves.yaml", "--stages",
                "align,laplace"]
        result = invoke_in(tmp_path, [*args, "-o", out.name])
        assert result.exit_code == 0, result.stderr
        assert result.stdout == ""
        if case == "joint_trajectory":
            assert "velocities" in result.stderr  # the recorded ones are dropped, and said so
        dumps[kind] = dump(out)
        # laptraj reads back what it wrote: the edited trajectory, exactly
        printed = invoke_in(tmp_path, [*args, "--output-format", "csv"])
        assert printed.exit_code == 0, printed.stderr
        table = np.loadtxt(io.StringIO(printed.stdout), delimiter=",", skiprows=1)
        again = read(out, TOPIC).trajectory
        assert ",".join(again.columns) == printed.stdout.splitlines()[0]
        np.testing.assert_allclose(again.table(), table, rtol=0, atol=1e-9)  # stamps: whole ns
        np.testing.assert_array_equal(again.table()[:, 1:], table[:, 1:])
    assert dumps["mcap"] == dumps["sqlite3"] == dumps["rosbag1"]
    expected = GOLDEN / "bags" / f"{case}.txt"
    if request.config.getoption("--update-golden"):
        expected.parent.mkdir(exist_ok=True)
        expected.write_text(dumps["mcap"])
    assert same(dumps["mcap"], expected.read_text()), f"the edited bag differs from {expected}"

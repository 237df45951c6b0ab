"""``laptraj batch`` over a LeRobot v3 dataset made in the test with pyarrow.

The dataset has ``meta/info.json``, episode metadata, a video file and two
data files (``data/chunk-000/file-000.parquet`` with episodes 0 and 1 as
two row groups, ``file-001.parquet`` with episode 2). The edit is checked
against a golden file, against ``laptraj edit`` of each episode as CSV, and
every other column and file is checked byte for byte; bad datasets are one
``Error:`` line naming the file, with nothing written.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.cli.helpers import invoke_in
from tests.cli.test_golden import GOLDEN, same

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

LENGTHS = (30, 25, 40)
SHARED = """\
constraints:
  - {index: 0, offset: [0.0, 0.0]}
  - {index: -1, offset: [1.0, -0.5]}
"""
OWN_1 = """\
constraints:
  - {index: 0, position: [0.0, 0.0]}
  - {index: 12, offset: [0.0, 2.0]}
  - {index: -1, offset: [0.0, 0.0]}
"""
ARGS = ["--stages", "align,laplace", "--columns", "observation.state", "--workers", "1"]
DATA = ("data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet")
EXPECTED = GOLDEN / "batch_lerobot_dataset" / "expected.csv"


def episode_table(episode, n, first_index):
    rng = np.random.default_rng(episode)
    state = np.cumsum(rng.normal(size=(n, 2)), axis=0).astype(np.float32)
    action = (state + 0.25).astype(np.float32)
    return pa.table({
        "observation.state": pa.array(state.tolist(), type=pa.list_(pa.float32())),
        "action": pa.array(action.tolist(), type=pa.list_(pa.float32())),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / np.float32(10)),
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.full(n, episode, dtype=np.int64)),
        "index": pa.array(first_index + np.arange(n, dtype=np.int64)),
        "task_index": pa.array(np.zeros(n, dtype=np.int64)),
    })


def make_dataset(root: Path) -> list:
    """A LeRobot v3 dataset of three episodes in two data files; returns the episode tables."""
    for folder in ("meta/episodes/chunk-000", "data/chunk-000",
                   "videos/observation.images.top/chunk-000"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    tables, first = [], 0
    for k, n in enumerate(LENGTHS):
        tables.append(episode_table(k, n, first))
        first += n
    with pq.ParquetWriter(root / DATA[0], tables[0].schema) as writer:
        writer.write_table(tables[0])
        writer.write_table(tables[1])
    pq.write_table(tables[2], root / DATA[1], compression="zstd")
    info = {"codebase_version": "v3.0", "robot_type": "so100", "fps": 10,
            "total_episodes": len(LENGTHS), "total_frames": sum(LENGTHS), "total_tasks": 1,
            "chunks_size": 1000,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/"
                          "file-{file_index:03d}.mp4",
            "features": {"observation.state": {"dtype": "float32", "shape": [2]},
                         "action": {"dtype": "float32", "shape": [2]}}}
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    (root / "meta/stats.json").write_text('{"observation.state": {"mean": [0.0, 0.0]}}\n')
    pq.write_table(pa.table({"episode_index": [0, 1, 2], "length": list(LENGTHS)}),
                   root / "meta/episodes/chunk-000/file-000.parquet")
    (root / "videos/observation.images.top/chunk-000/file-000.mp4").write_bytes(
        bytes(range(256)) * 4)
    return tables


@pytest.fixture
def dataset(tmp_path):
    root = tmp_path / "ds"
    tables = make_dataset(root)
    (tmp_path / "moves.yaml").write_text(SHARED)
    (root / "episode_000001.constraints.yaml").write_text(OWN_1)
    return tmp_path, root, tables


def files_of(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def states(path: Path) -> np.ndarray:
    return np.array(pq.read_table(path).column("observation.state").to_pylist(), dtype=float)


def as_csv(rows) -> str:
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return out.getvalue()


def test_batch_edits_every_episode_into_a_dataset_of_the_same_layout(dataset, request):
    tmp, root, tables = dataset
    result = invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", *ARGS])
    assert result.exit_code == 0, result.stderr
    assert result.stdout == ""
    assert result.stderr.startswith("3 episodes: 3 done, 0 skipped, 0 failed")
    out = tmp / "out"
    before, after = files_of(root), files_of(out)
    assert sorted(after) == sorted(before)
    for name in before:  # everything but the data files byte for byte
        if name not in DATA:
            assert after[name] == before[name], name
    assert not [p for p in os.listdir(tmp) if p.startswith(".")]  # no temporary left
    for name in DATA:  # same schema, row groups, compression; only the state edited
        old, new = pq.ParquetFile(root / name), pq.ParquetFile(out / name)
        assert new.schema_arrow.equals(old.schema_arrow, check_metadata=True)
        assert [new.metadata.row_group(i).num_rows for i in range(new.num_row_groups)] == \
            [old.metadata.row_group(i).num_rows for i in range(old.num_row_groups)]
        assert new.metadata.row_group(0).column(0).compression == \
            old.metadata.row_group(0).column(0).compression
        a, b = old.read(), new.read()
        for column in a.schema.names:
            if column != "observation.state":
                assert b.column(column).equals(a.column(column)), (name, column)
    edited = np.vstack([states(out / DATA[0]), states(out / DATA[1])])
    original = np.vstack([np.array(t.column("observation.state").to_pylist()) for t in tables])
    bounds = np.cumsum((0, *LENGTHS))
    for k in range(3):  # the constraints hold (to float32, the column's type)
        ep, was = edited[bounds[k]:bounds[k + 1]], original[bounds[k]:bounds[k + 1]]
        if k == 1:
            np.testing.assert_array_equal(ep[0], [0.0, 0.0])
            np.testing.assert_array_equal(ep[12], np.float32(was[12] + [0.0, 2.0]))
            np.testing.assert_array_equal(ep[-1], was[-1])
        else:
            np.testing.assert_array_equal(ep[0], was[0])
            np.testing.assert_array_equal(ep[-1], np.float32(was[-1] + [1.0, -0.5]))
    rows = [["episode", "frame", "observation.state.0", "observation.state.1"]]
    for k in range(3):
        for i, row in enumerate(edited[bounds[k]:bounds[k + 1]].tolist()):
            rows.append([k, i, repr(row[0]), repr(row[1])])
    text = as_csv(rows)
    if request.config.getoption("--update-golden"):
        EXPECTED.parent.mkdir(exist_ok=True)
        EXPECTED.write_text(text)
    assert same(text, EXPECTED.read_text()), f"the edited dataset differs from {EXPECTED}"


def test_each_episode_as_laptraj_edit_of_its_csv(dataset):
    """The dataset's episode k is ``laptraj edit`` of episode k as CSV, stored as float32."""
    tmp, root, tables = dataset
    assert invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", *ARGS]).exit_code == 0
    edited = np.vstack([states(tmp / "out" / DATA[0]), states(tmp / "out" / DATA[1])])
    at = 0
    for k, table in enumerate(tables):
        state = np.array(table.column("observation.state").to_pylist())
        times = table.column("timestamp").to_numpy().astype(float).tolist()
        rows = [["t", "a", "b"]] + [[repr(t), repr(x), repr(y)]
                                    for t, (x, y) in zip(times, state.tolist(), strict=True)]
        (tmp / f"ep{k}.csv").write_text(as_csv(rows))
        cfile = "ds/episode_000001.constraints.yaml" if k == 1 else "moves.yaml"
        result = invoke_in(tmp, ["edit", f"ep{k}.csv", "-c", cfile, "--stages",
                                 "align,laplace"])
        assert result.exit_code == 0, result.stderr
        got = np.loadtxt(io.StringIO(result.stdout), delimiter=",", skiprows=1)[:, 1:]
        np.testing.assert_array_equal(edited[at:at + len(state)], got.astype(np.float32))
        at += len(state)


def test_an_existing_output_dataset_is_skipped_then_replaced_with_overwrite(dataset):
    tmp, root, _ = dataset
    assert invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", *ARGS]).exit_code == 0
    first = files_of(tmp / "out")
    again = invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", *ARGS])
    assert again.exit_code == 0
    assert "3 episodes: 0 done, 3 skipped, 0 failed" in again.stderr
    (tmp / "moves.yaml").write_text(SHARED.replace("[1.0, -0.5]", "[2.0, 0.0]"))
    over = invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", "--overwrite",
                           *ARGS])
    assert over.exit_code == 0, over.stderr
    now = files_of(tmp / "out")
    assert now[DATA[1]] != first[DATA[1]] and now["meta/info.json"] == first["meta/info.json"]
    assert not [p for p in os.listdir(tmp) if p.startswith(".")]


def _rewrite(path: Path, change):
    pq.write_table(change(pq.read_table(path)), path)


def _episodes(value):
    def change(table):
        i = table.schema.get_field_index("episode_index")
        return table.set_column(i, "episode_index", pa.array(np.full(table.num_rows, value)))
    return change


BAD = {
    "missing meta": (lambda r: os.remove(r / "meta/info.json"),
                     r"^Error: ds/meta/info\.json: missing: a LeRobot dataset describes itself "
                     r"in meta/info\.json$"),
    "bad json": (lambda r: (r / "meta/info.json").write_text('{\n "total_episodes": 3,\n}'),
                 r"^Error: ds/meta/info\.json: line 3: not valid JSON"),
    "version 2": (lambda r: (r / "meta/info.json").write_text(
        json.dumps({"codebase_version": "v2.1", "total_episodes": 3})),
        r"^Error: ds/meta/info\.json: codebase_version is 'v2\.1': only LeRobot v3"),
    "no data": (lambda r: shutil.rmtree(r / "data"),
                r"^Error: ds/data: no data files \(data/chunk-\*/file-\*\.parquet\)"),
    "constraints of no episode": (
        lambda r: (r / "episode_000007.constraints.yaml").write_text(SHARED),
        r"^Error: ds/episode_000007\.constraints\.yaml: episode 7 is out of range: "
        r"meta/info\.json has total_episodes 3$"),
    "episode out of range": (
        lambda r: _rewrite(r / DATA[1], _episodes(3)),
        r"failed: ds/data/chunk-000/file-001\.parquet: row 0: episode 3 is out of range: "
        r"meta/info\.json has total_episodes 3\nError: no dataset written: 1 of 3 episodes "
        r"failed$"),
    "no episode column": (
        lambda r: _rewrite(r / DATA[1], lambda t: t.drop(["episode_index"])),
        r"failed: ds/data/chunk-000/file-001\.parquet: no column 'episode_index' \(a LeRobot "
        r"data file has 'episode_index' and 'timestamp'; columns: observation\.state, "),
    "text column": (
        lambda r: _rewrite(r / DATA[1], lambda t: t.set_column(
            0, "observation.state", pa.array(["a"] * t.num_rows))),
        r"failed: ds/data/chunk-000/file-001\.parquet: episode 2: column 'observation\.state' "
        r"is not numeric \(string\)\nError: no dataset written: 1 of 3 episodes failed$"),
    "episode in two files": (
        lambda r: _rewrite(r / DATA[1], _episodes(1)),
        r"failed: episode_000001: in more than one data file \(ds/data/chunk-000/"
        r"file-000\.parquet, ds/data/chunk-000/file-001\.parquet\)\nfailed: episode_000002: in "
        r"meta/info\.json \(total_episodes 3\) but in no data file\n"),
    "truncated data": (
        lambda r: (r / DATA[0]).write_bytes((r / DATA[0]).read_bytes()[:200]),
        r"failed: ds/data/chunk-000/file-000\.parquet: not a readable Parquet file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_datasets_are_named_and_nothing_is_written(dataset, case):
    tmp, root, _ = dataset
    spoil, message = BAD[case]
    spoil(root)
    result = invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", *ARGS])
    assert result.exit_code == 1, result.stderr
    assert len(result.stderr.strip().splitlines()[-1:]) == 1
    assert result.stderr.strip().splitlines()[-1].startswith("Error: ")
    import re

    assert re.search(message, result.stderr.strip(), re.MULTILINE), result.stderr
    assert not (tmp / "out").exists()
    assert not [p for p in os.listdir(tmp) if p.startswith(".")]
    assert "Traceback" not in result.stderr


def test_retime_and_a_missing_pyarrow_are_one_error(dataset, monkeypatch):
    tmp, _, _ = dataset
    result = invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", "--stages",
                             "align,laplace,retime", "--workers", "1"])
    assert result.exit_code == 1
    assert result.stderr == ("Error: ds: the retime stage changes an episode's frames; a "
                             "LeRobot dataset keeps them (fps in meta/info.json): leave retime "
                             "out\n")
    import sys

    for name in [m for m in sys.modules if m == "pyarrow" or m.startswith("pyarrow.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    result = invoke_in(tmp, ["batch", "ds", "-o", "out", "-c", "moves.yaml", *ARGS])
    assert result.exit_code == 1
    assert result.stderr == ("Error: a LeRobot dataset needs the optional package 'pyarrow': "
                             "pip install 'laptraj[arrow]'\n")
    assert not (tmp / "out").exists()


def test_an_episode_without_constraints_fails_and_its_own_file_is_used(dataset):
    tmp, root, _ = dataset
    result = invoke_in(tmp, ["batch", "ds", "-o", "out", *ARGS, "--summary", "s.json"])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("3 episodes: 1 done, 0 skipped, 2 failed")
    assert lines[1:] == [
        f"failed: ds/{DATA[0]}: episode 0: no constraints: expected "
        "episode_000000.constraints.yaml in the dataset folder or a shared -c file",
        f"failed: ds/{DATA[1]}: episode 2: no constraints: expected "
        "episode_000002.constraints.yaml in the dataset folder or a shared -c file",
        "Error: no dataset written: 2 of 3 episodes failed"]
    records = json.loads((tmp / "s.json").read_text())["files"]
    assert [(r["path"], r["status"]) for r in records] == [
        ("episode_000000", "failed"), ("episode_000001", "done"), ("episode_000002", "failed")]
    assert records[1]["constraint_error"] < 1e-12
    assert not (tmp / "out").exists()

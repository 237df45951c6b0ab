"""Input files that used to be misread: each is read correctly or is one ``Error:`` line.

- a pipeline file without content (``--config empty.yaml``) ran the default
  pipeline; it is refused, naming the file;
- a CSV with old Mac line endings (a carriage return alone) was read as a
  header of one long row ("header only"); it is read as the lines it has, and
  a file mixing lone carriage returns with newlines is refused, naming the line.
"""

from __future__ import annotations

import numpy as np
import pytest

from laptraj.errors import InputError
from laptraj.io.csvfile import parse
from tests.cli.helpers import invoke_in
from tests.cli.test_edit_errors import snapshot

MOVES = "constraints:\n  - {index: 0, position: [0, 0]}\n  - {index: -1, position: [3, 1]}\n"
ROWS = ["x,y", "0,0", "1,0.5", "2,0.25", "3,0"]


def _folder(tmp_path):
    (tmp_path / "line.csv").write_text("\n".join(ROWS) + "\n")
    (tmp_path / "moves.yaml").write_text(MOVES)
    return tmp_path


@pytest.mark.parametrize("text", ["", "\n\n", "# stages: [align]\n", "---\n", "null\n"])
@pytest.mark.parametrize("command", ["edit", "batch"])
def test_a_pipeline_file_without_content_is_refused(tmp_path, text, command):
    folder = _folder(tmp_path)
    (folder / "pipe.yaml").write_text(text)
    args = ["edit", "line.csv", "-o", "out.csv"] if command == "edit" else \
        ["batch", ".", "-o", "edited"]
    before = snapshot(folder)
    result = invoke_in(folder, [*args, "-c", "moves.yaml", "--config", "pipe.yaml"])
    assert (result.exit_code, result.stdout) == (1, "")
    assert result.stderr == "Error: pipe.yaml: the pipeline file is empty\n"
    assert snapshot(folder) == before


def test_a_pipeline_file_with_a_mapping_still_runs(tmp_path):
    folder = _folder(tmp_path)
    (folder / "pipe.yaml").write_text("stages: [align, laplace]\n")
    result = invoke_in(folder, ["edit", "line.csv", "-c", "moves.yaml", "--config", "pipe.yaml"])
    assert result.exit_code == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "3.0,1.0"


@pytest.mark.parametrize("use_arrow", [False, True])
@pytest.mark.parametrize("end", ["\r", "\r\n"])
def test_carriage_return_line_ends_read_as_newlines(end, use_arrow):
    if use_arrow:
        pytest.importorskip("pyarrow")
    expected = parse(("\n".join(ROWS) + "\n").encode(), "line.csv", use_arrow=use_arrow)
    got = parse((end.join(ROWS) + end).encode(), "mac.csv", use_arrow=use_arrow)
    assert got.columns == expected.columns == ("x", "y")
    np.testing.assert_array_equal(got.points, expected.points)
    assert got.points.shape == (4, 2)


def test_old_mac_line_endings_give_the_same_edit(tmp_path):
    folder = _folder(tmp_path)
    (folder / "mac.csv").write_bytes(("\r".join(ROWS) + "\r").encode())
    want = invoke_in(folder, ["edit", "line.csv", "-c", "moves.yaml"])
    got = invoke_in(folder, ["edit", "mac.csv", "-c", "moves.yaml"])
    assert (got.exit_code, got.stderr) == (0, "")
    assert got.stdout == want.stdout


def test_an_error_in_an_old_mac_file_names_its_line():
    with pytest.raises(InputError, match=r"^mac\.csv:3: column 'x': not a number: 'a'$"):
        parse(b"x,y\r0,0\ra,1\r2,2\r", "mac.csv")


def test_mixed_line_endings_are_refused_naming_the_line(tmp_path):
    with pytest.raises(InputError) as info:
        parse(b"x,y\n0,0\r\n1,1\r2,2\n", "mixed.csv")
    assert str(info.value) == (
        "mixed.csv:3: a carriage return alone ends a line (old Mac line endings) in a file "
        "whose other lines end with a newline: use one kind of line ending")
    folder = _folder(tmp_path)
    (folder / "mixed.csv").write_bytes(b"x,y\n0,0\n1,1\r2,2\n")
    result = invoke_in(folder, ["edit", "mixed.csv", "-c", "moves.yaml", "-o", "out.csv"])
    assert (result.exit_code, result.stdout) == (1, "")
    assert result.stderr.startswith("Error: mixed.csv:3: a carriage return alone ends a line")
    assert not (folder / "out.csv").exists()

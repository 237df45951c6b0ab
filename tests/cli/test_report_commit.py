"""A report that cannot be written stops the command before its result is written.

``laptraj edit ... -o out.csv --report /dev/full`` wrote ``out.csv`` and then
failed on the report: a failed command left an output behind. The report is
now written first (to its temporary file, or a device straight through), and
put in place only once the result is: either both are written or neither.
"""

from __future__ import annotations

import os

import pytest

from tests.cli.helpers import invoke_in
from tests.cli.test_edit_errors import check_failure, snapshot

MOVES = "constraints:\n  - {index: 0, position: [0, 0]}\n  - {index: -1, position: [3, 1]}\n"
TIMED = "t,x,y\n0,0,0\n1,1,0.5\n2,2,0.25\n3,3,0\n"
FULL = "/dev/full"
needs_full = pytest.mark.skipif(not os.path.exists(FULL), reason="no /dev/full here")


class Outcome:
    def __init__(self, result):
        self.code, self.stdout, self.stderr = result.exit_code, result.stdout, result.stderr


def _run(folder, args):
    return Outcome(invoke_in(folder, args))


def _folder(tmp_path, old_output: bool):
    (tmp_path / "line.csv").write_text(TIMED)
    (tmp_path / "moves.yaml").write_text(MOVES)
    if old_output:
        (tmp_path / "out.csv").write_text("x,y\nold\n")
        (tmp_path / "report.json").write_text("{\"old\": true}\n")
    return tmp_path


COMMANDS = {
    "edit": ["edit", "line.csv", "-c", "moves.yaml"],
    "retime": ["retime", "line.csv", "--duration", "2"],
}


@needs_full
@pytest.mark.parametrize("old_output", [False, True])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_report_to_a_full_device_leaves_no_output(tmp_path, command, old_output):
    folder = _folder(tmp_path, old_output)
    before = snapshot(folder)
    out = _run(folder, [*COMMANDS[command], "-o", "out.csv", "--report", FULL])
    assert check_failure(out, 1) == "Error: /dev/full: cannot write: No space left on device"
    assert snapshot(folder) == before


@needs_full
@pytest.mark.parametrize("old_output", [False, True])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_output_to_a_full_device_leaves_no_report(tmp_path, command, old_output):
    folder = _folder(tmp_path, old_output)
    before = snapshot(folder)
    out = _run(folder, [*COMMANDS[command], "-o", FULL, "--report", "report.json"])
    assert check_failure(out, 1) == "Error: /dev/full: cannot write: No space left on device"
    assert snapshot(folder) == before  # no report, no temporary file left


@needs_full
def test_a_report_to_a_full_device_writes_nothing_on_stdout(tmp_path):
    folder = _folder(tmp_path, False)
    out = _run(folder, [*COMMANDS["edit"], "--report", FULL])
    assert check_failure(out, 1) == "Error: /dev/full: cannot write: No space left on device"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_report_and_its_output_are_both_written(tmp_path, command):
    folder = _folder(tmp_path, True)
    out = _run(folder, [*COMMANDS[command], "-o", "out.csv", "--report", "report.json", "-v"])
    assert out.code == 0, out.stderr
    assert (folder / "out.csv").read_text().startswith(("t,x,y\n", "t,x,y,"))
    assert '"stages"' in (folder / "report.json").read_text()
    assert out.stderr.splitlines()[0].startswith(("align: ", "retime: "))
    assert sorted(os.listdir(folder)) == ["line.csv", "moves.yaml", "out.csv", "report.json"]


@needs_full
def test_a_full_device_among_several_outputs_replaces_no_file(tmp_path):
    """compare's folder: a link to /dev/full among its files used to fail after the
    other files were replaced."""
    from laptraj.errors import OutputError
    from laptraj.io.atomic import write_all_atomic

    (tmp_path / "a.csv").write_text("old")
    os.symlink(FULL, tmp_path / "metrics.csv")
    before = snapshot(tmp_path)
    with pytest.raises(OutputError, match=r"metrics\.csv: cannot write: No space left on device"):
        write_all_atomic([(tmp_path / "a.csv", lambda s: s.write("new"), False),
                          (str(tmp_path / "metrics.csv"), lambda s: s.write("m"), False)])
    assert snapshot(tmp_path) == before

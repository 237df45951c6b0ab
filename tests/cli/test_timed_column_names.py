"""A coordinate column named like a timed output column (``v_x``) is refused before any work.

The error names the trajectory file, the repeated column and the coordinates,
in ``retime``, ``edit --retime`` and as batch's per-file reason.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

MESSAGE = ("vx.csv: the timed output's column names would repeat: v_x (retiming adds t, "
           "v_<axis> and a_<axis> columns to the coordinates x, v_x); rename the trajectory's "
           "column(s)")


def run(folder, *args):
    return subprocess.run([sys.executable, "-m", "laptraj_cli.main", *args], cwd=folder,
                          capture_output=True, text=True, timeout=60)


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "vx.csv").write_text("x,v_x\n0,0\n1,0\n2,1\n")
    (tmp_path / "c.yaml").write_text("constraints:\n  - {index: 0, position: [0, 1]}\n")
    return tmp_path


@pytest.mark.parametrize("args", [
    ["retime", "in/vx.csv", "--method", "quintic", "--duration", "2", "-o", "out.csv"],
    ["edit", "in/vx.csv", "-c", "c.yaml", "--retime", "quintic", "--duration", "2",
     "-o", "out.csv"],
])
def test_retime_and_edit_name_the_file_and_the_columns(folder, args):
    proc = run(folder, *args)
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert proc.stderr == f"Error: in/{MESSAGE}\n"
    assert not (folder / "out.csv").exists()


def test_batch_gives_the_same_reason_for_the_file(folder):
    proc = run(folder, "batch", "in", "-o", "out", "-c", "c.yaml", "--retime", "quintic",
               "--duration", "2", "--workers", "1")
    assert proc.returncode == 1, proc.stderr  # every file failed: nothing could be done
    assert f"failed: in/{MESSAGE}\n" in proc.stderr

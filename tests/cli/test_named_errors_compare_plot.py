"""Errors that name the file (and option) they are about: compare without constraints, plot limits.

Each is one ``Error:`` line starting with the file it is about; nothing is written.
"""

from __future__ import annotations

import subprocess
import sys


def run(folder, *args):
    return subprocess.run([sys.executable, "-m", "laptraj_cli.main", *args], cwd=folder,
                          capture_output=True, text=True, timeout=60)


def test_compare_with_an_empty_constraints_file_names_it(tmp_path):
    (tmp_path / "t.csv").write_text("x,y\n0,0\n1,0\n2,1\n3,1\n")
    (tmp_path / "none.yaml").write_text("constraints: []\n")
    proc = run(tmp_path, "compare", "t.csv", "-c", "none.yaml", "-o", "report")
    assert proc.returncode == 1
    assert proc.stderr == ("Error: none.yaml: no constraints; compare's methods need at least "
                           "one (align moves the reference onto them)\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["none.yaml", "t.csv"]


def test_plot_limits_name_the_option_and_the_axes(tmp_path):
    (tmp_path / "t.csv").write_text("x,y\n0,0\n1,0\n2,1\n3,1\n")
    (tmp_path / "timed.csv").write_text("t,x,y\n0,0,0\n1,1,0\n2,2,1\n3,3,1\n")
    for option in ("--vmax", "--amax"):
        proc = run(tmp_path, "plot", "t.csv", "timed.csv", "--profile", option, "1,2,3",
                   "-o", "p.png")
        assert proc.returncode == 1
        assert proc.stderr == (f"Error: t.csv: {option} needs 1 value or 2 (one per axis: x, y), "
                               "got 3\n")
    assert not (tmp_path / "p.png").exists()

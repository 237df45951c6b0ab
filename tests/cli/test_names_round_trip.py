"""What ``edit`` writes it reads: column names that look like numbers, YAML words or CSV syntax.

Each name survives CSV -> CSV, CSV -> YAML and YAML -> CSV through the command
line, and a second edit of an output writes the same bytes again.
"""

from __future__ import annotations

import subprocess
import sys

NAMES = ["1e3", "inf", "nan", "a\nb", "c,d", 'q"r', "null", "~", "true", "yes", "#a", " s",
         "x: y", ".inf", "-2", "[1]"]


def edit(folder, source, output):
    proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", "edit", source, "-c",
                           "c.yaml", "-o", output], cwd=folder, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""


def columns(folder, name):
    from laptraj.io import load_trajectory

    with open(folder / name, "rb") as stream:
        return load_trajectory(stream, name).trajectory.columns


def test_odd_column_names_round_trip_through_edit(tmp_path):
    header = ",".join('"' + name.replace('"', '""') + '"' for name in NAMES)
    rows = "".join(",".join(str((i * (j + 1)) % 5) for j in range(len(NAMES))) + "\n"
                   for i in range(4))
    (tmp_path / "in.csv").write_text(header + "\n" + rows)
    target = [1.0] + [0.0] * (len(NAMES) - 1)
    (tmp_path / "c.yaml").write_text(f"constraints:\n  - {{index: 0, position: {target}}}\n")
    edit(tmp_path, "in.csv", "a.csv")
    edit(tmp_path, "a.csv", "b.csv")
    edit(tmp_path, "in.csv", "a.yaml")
    edit(tmp_path, "a.yaml", "c.csv")
    edit(tmp_path, "a.yaml", "b.yaml")
    for out in ("a.csv", "b.csv", "a.yaml", "b.yaml", "c.csv"):
        assert columns(tmp_path, out) == tuple(NAMES), out
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "c.csv").read_bytes()
    assert (tmp_path / "a.yaml").read_bytes() == (tmp_path / "b.yaml").read_bytes()

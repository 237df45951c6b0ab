"""Text inputs and outputs without pyarrow: missing, blocked or broken, never a traceback.

pyarrow is optional; its C paths (large CSV inputs and outputs, batch workers)
must fall back to numpy with the same result and the same ``Error:`` lines.
"""

from __future__ import annotations

import builtins
import io
import subprocess
import sys

import numpy as np
import pytest

from laptraj import InputError
from laptraj.io.csvfile import parse
from laptraj.io.text import arrow_available, prefer_arrow, write_rows

BAD = b"x,y\n0,0\n1_000,0\n2,1\n"
GOOD = b"x,y\n0,0\n1,0.5\n2,1\n"


def _block_by_import(monkeypatch):
    """pyarrow installed (find_spec finds it) but its import fails, as for a broken install."""
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "pyarrow" or name.startswith("pyarrow."):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real(name, *args, **kwargs)

    for name in [m for m in sys.modules if m == "pyarrow" or m.startswith("pyarrow.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(builtins, "__import__", fake)


def _block_by_none(monkeypatch):
    for name in [m for m in sys.modules if m == "pyarrow" or m.startswith("pyarrow.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pyarrow", None)


@pytest.mark.parametrize("block", [_block_by_import, _block_by_none])
def test_forced_arrow_paths_fall_back_to_numpy(block, monkeypatch):
    block(monkeypatch)
    assert arrow_available() is False
    with pytest.raises(InputError, match=r"^a\.csv:3: column 'x': not a number: '1_000'$"):
        parse(BAD, "a.csv", use_arrow=True)
    np.testing.assert_array_equal(parse(GOOD, "a.csv", use_arrow=True).points,
                                  [[0, 0], [1, 0.5], [2, 1]])
    table = np.array([[0.1, 2.0], [1e300, -3.5]])
    forced, plain = io.BytesIO(), io.BytesIO()
    write_rows(forced, table, [False, False], None, use_arrow=True)
    write_rows(plain, table, [False, False], None, use_arrow=False)
    assert forced.getvalue() == plain.getvalue() == b"0.1,2.0\n1e+300,-3.5\n"
    assert prefer_arrow(True) is False
    prefer_arrow(False)


BLOCKER = """
import builtins, sys
real = builtins.__import__
def fake(name, *args, **kwargs):
    if name == "pyarrow" or name.startswith("pyarrow."):
        raise ModuleNotFoundError("No module named " + repr(name))
    return real(name, *args, **kwargs)
builtins.__import__ = fake
import laptraj.io.csvfile
laptraj.io.csvfile.ARROW_BYTES = 0   # every input takes the large-file path
import laptraj_cli.main
sys.argv = ["laptraj", *sys.argv[1:]]
laptraj_cli.main.main()
"""


def test_cli_without_pyarrow_reports_a_bad_cell_as_one_error(tmp_path):
    (tmp_path / "u.csv").write_bytes(BAD)
    (tmp_path / "c.yaml").write_text("constraints:\n  - {index: 0, position: [0, 1]}\n")
    proc = subprocess.run([sys.executable, "-c", BLOCKER, "edit", "u.csv", "-c", "c.yaml"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr == "Error: u.csv:3: column 'x': not a number: '1_000'\n"

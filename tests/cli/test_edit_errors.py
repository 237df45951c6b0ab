"""Bad input, and degenerate-but-valid input, for ``laptraj edit``.

Every bad input must end with exit status 1 (2 for usage errors), one line
``Error: ...`` on stderr naming the file (and the line, column or constraint
where it applies), nothing on stdout, and the folder exactly as it was: no
output file, an existing output file byte-identical, no temporary files.
Degenerate inputs that are valid (standstill samples, coinciding targets,
collinear correspondences, d = 1 or 5, ...) must succeed with finite output.

Most cases run in-process through :class:`click.testing.CliRunner` (stderr is
kept apart from stdout since click 8.2); a subset, and everything that
involves stdin, shell pipes or code execution, runs the installed command in
a real subprocess (``python -m laptraj_cli.main``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.cli.helpers import invoke_in, run_in

N = 30  # samples of the default trajectory


# ----------------------------------------------------------------- inputs


def curve(n: int = N, d: int = 2) -> np.ndarray:
    """A smooth, non-degenerate test curve, shape (n, d)."""
    s = np.linspace(0.0, 1.0, n)
    cols = [10.0 * s, 3.0 * np.sin(3.0 * s)]
    cols += [np.cos((2.0 + j) * s) + 0.5 * j * s for j in range(d - 2)]
    return np.column_stack(cols[:d])


def csv_text(points, columns=None, times=None) -> str:
    points = np.asarray(points, dtype=float)
    columns = list(columns or [f"x{j}" for j in range(points.shape[1])])
    lines = [",".join((["t"] if times is not None else []) + columns)]
    for i, row in enumerate(points.tolist()):
        cells = ([repr(float(times[i]))] if times is not None else []) + [repr(v) for v in row]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


TRAJ = csv_text(curve(), ["x", "y"])
TIMED = csv_text(curve(), ["x", "y"], times=np.linspace(0.0, 2.9, N))
MOVES = """\
constraints:
  - index: 0
    position: [1.0, 1.0]
  - index: 15
    offset: [0.0, -1.0]
  - index: -1
    position: [9.0, 2.0]
"""
ONE_MOVE = "constraints:\n  - index: 0\n    position: [1.0, 1.0]\n"
SENTINEL = b"an existing output file\n"
BIG = csv_text(np.column_stack([np.arange(1000.0), np.arange(1000.0) % 7]), ["x", "y"])


def constraints(*entries: str) -> str:
    """A constraints file; the first entry starts on line 2, each entry takes 2 lines."""
    return "constraints:\n" + "".join(entries)


def entry(key: str, where, vector_key: str = "position", vector="[1.0, 1.0]", extra="") -> str:
    return f"  - {key}: {where}\n    {vector_key}: {vector}\n{extra}"


def populate(folder: Path, files: dict) -> None:
    """Write the default inputs plus ``files`` (str text, bytes, or None for a folder)."""
    base = {"traj.csv": TRAJ, "timed.csv": TIMED, "moves.yaml": MOVES, "out.csv": SENTINEL}
    for name, content in {**base, **files}.items():
        path = folder / name
        if content is None:
            path.mkdir()
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_bytes(content.encode("utf-8"))


def snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder`` (hidden ones too) with its bytes (None for folders)."""
    out: dict[str, bytes | None] = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs:
            out[os.path.relpath(os.path.join(root, name), folder)] = None
        for name in files:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, folder)
            out[rel] = ("->" + os.readlink(path)).encode() if os.path.islink(path) else \
                Path(path).read_bytes()
    return out


# ---------------------------------------------------------------- running


@dataclasses.dataclass
class Outcome:
    code: int
    stdout: str
    stderr: str


def run_inprocess(args, folder: Path, stdin: str | None = None) -> Outcome:
    result = invoke_in(folder, ["edit", *args], input=stdin, catch_exceptions=False)
    return Outcome(result.exit_code, result.stdout, result.stderr)


def run_subprocess(args, folder: Path, stdin: bytes | None = None) -> Outcome:
    proc = run_in(folder, ["edit", *args], input=stdin if stdin is not None else b"",
                  timeout=60)
    return Outcome(proc.returncode, proc.stdout.decode("utf-8", "replace"),
                   proc.stderr.decode("utf-8", "replace"))


def check_failure(outcome: Outcome, code: int, needles=(), forbidden=()) -> str:
    """Check the failure contract; return the ``Error:`` line."""
    detail = f"exit {outcome.code}\nstdout: {outcome.stdout!r}\nstderr: {outcome.stderr!r}"
    assert outcome.code == code, detail
    assert outcome.stdout == "", detail
    assert "Traceback" not in outcome.stderr, detail
    lines = outcome.stderr.splitlines()
    errors = [line for line in lines if line.startswith("Error: ")]
    assert len(errors) == 1, detail
    if code == 1:
        assert lines == errors, detail  # exactly one line, nothing else
    else:
        # click's usage errors: "Usage: ...", "Try '... --help' ...", a blank line, "Error: ..."
        assert all(not line.strip() or line.startswith(("Usage: ", "Try ", "Error: "))
                   for line in lines), detail
    message = errors[0]
    for needle in needles:
        assert needle in message, f"{needle!r} missing from {message!r}"
    for bad in forbidden:
        assert bad not in message, f"{bad!r} should not be in {message!r}"
    return message


# ---------------------------------------------------------- the bad cases


@dataclasses.dataclass
class Case:
    id: str
    args: list[str]
    needles: tuple[str, ...] = ()
    files: dict = dataclasses.field(default_factory=dict)
    code: int = 1
    forbidden: tuple[str, ...] = ("np.float64", "Traceback")
    subprocess: bool = False  # also run in a real process (writing to stdout)


def case(id, args, *needles, files=None, code=1, forbidden=("np.float64",), sub=False) -> Case:
    return Case(id, shlex.split(args) if isinstance(args, str) else args, needles,
                files or {}, code, forbidden, sub)


T = "traj.csv -c moves.yaml"
C = "traj.csv -c c.yaml"

TRAJECTORY_CASES = [
    case("missing-file", "nope.csv -c moves.yaml", "nope.csv", sub=True),
    case("empty-file", "e.csv -c moves.yaml", "e.csv", files={"e.csv": ""}, sub=True),
    case("blank-lines-only", "e.csv -c moves.yaml", "e.csv", files={"e.csv": "\n  \n\n"}),
    case("header-only", "h.csv -c moves.yaml", "h.csv", files={"h.csv": "x,y\n"}),
    case("header-only-with-comments", "h.csv -c moves.yaml", "h.csv",
         files={"h.csv": "# a\nx,y\n# b\n\n"}),
    case("comment-only", "c.csv -c moves.yaml", "c.csv", files={"c.csv": "# a\n# b\n"}),
    case("ragged-long-row", "r.csv -c moves.yaml", "r.csv:3",
         files={"r.csv": "x,y\n0,0\n1,0,3\n2,1\n"}, sub=True),
    case("ragged-short-row", "r.csv -c moves.yaml", "r.csv:4",
         files={"r.csv": "x,y\n0,0\n1,0\n2\n3,1\n"}),
    case("empty-cell", "r.csv -c moves.yaml", "r.csv:3", "'y'",
         files={"r.csv": "x,y\n0,0\n1,\n2,1\n"}),
    case("non-numeric-cell", "n.csv -c moves.yaml", "n.csv:4", "'y'", "abc",
         files={"n.csv": "x,y\n0,0\n1,0\n2,abc\n3,1\n"}, sub=True),
    case("nul-byte", "n.csv -c moves.yaml", "n.csv:3",
         files={"n.csv": b"x,y\n0,0\n1,0\x00\n2,1\n"}),
    *[case(f"non-finite-{v}", "f.csv -c moves.yaml", "f.csv:4", "'x'", v,
           files={"f.csv": f"x,y\n0,0\n1,0\n{v},1\n3,1\n"})
      for v in ("nan", "NaN", "inf", "-inf", "Infinity", "1e309", "-1e400")],
    case("one-sample", "one.csv -c moves.yaml", "one.csv", "2",
         files={"one.csv": "x,y\n0,0\n"}),
    case("duplicate-columns", "dup.csv -c moves.yaml", "dup.csv", "'x'",
         files={"dup.csv": "x,y,x\n0,0,0\n1,1,1\n2,1,2\n"}),
    case("numbers-as-header", "nh.csv -c moves.yaml", "nh.csv:1",
         files={"nh.csv": "0,0\n1,1\n2,2\n"}),
    case("empty-column-name", "en.csv -c moves.yaml", "en.csv:1",
         files={"en.csv": "x,,y\n0,0,0\n1,1,1\n"}),
    case("two-time-columns", "tt.csv -c moves.yaml", "tt.csv",
         files={"tt.csv": "t,time,x\n0,0,0\n1,1,1\n2,2,2\n"}),
    case("time-column-only", "ot.csv -c moves.yaml", "ot.csv", files={"ot.csv": "t\n0\n1\n2\n"}),
    case("time-repeats", "nt.csv -c moves.yaml", "nt.csv",
         files={"nt.csv": "t,x,y\n0,0,0\n1,1,0\n1,2,1\n3,3,1\n"}),
    case("time-decreases", "nt.csv -c moves.yaml", "nt.csv",
         files={"nt.csv": "x,time,y\n0,0,0\n1,2,0\n2,1.5,1\n3,3,1\n"}),
    case("non-utf8-binary", "bin.csv -c moves.yaml", "bin.csv", "UTF-8",
         files={"bin.csv": b"x,y\n0,0\n\xff\xfe\x00\x81garbage\n"}, sub=True),
    case("latin1-text", "l.csv -c moves.yaml", "l.csv",
         files={"l.csv": "x,y\n0,0\n1,1 # caf\xe9\n".encode("latin-1")}),
    case("utf16-text", "u.csv -c moves.yaml", "u.csv",
         files={"u.csv": "x,y\n0,0\n1,1\n2,2\n".encode("utf-16")}),
    case("directory", "adir -c moves.yaml", "adir", files={"adir": None}, sub=True),
    case("format-yaml-on-csv", f"{T} --format yaml", "traj.csv"),
    case("yaml-content-in-csv-file", "y.csv -c moves.yaml", "y.csv",
         files={"y.csv": "columns: [x, y]\npoints: [[0, 0], [1, 1]]\n"}),
    # YAML trajectories
    case("yaml-list-not-mapping", "y.yaml -c moves.yaml", "y.yaml",
         files={"y.yaml": "- [0, 0]\n- [1, 1]\n"}),
    case("yaml-scalar", "y.yaml -c moves.yaml", "y.yaml", files={"y.yaml": "42\n"}),
    case("yaml-missing-columns", "y.yaml -c moves.yaml", "y.yaml", "columns",
         files={"y.yaml": "points: [[0, 0], [1, 1]]\n"}),
    case("yaml-missing-points", "y.yaml -c moves.yaml", "y.yaml", "points",
         files={"y.yaml": "columns: [x, y]\n"}),
    case("yaml-unknown-key", "y.yaml -c moves.yaml", "y.yaml", "colour",
         files={"y.yaml": "columns: [x, y]\npoints: [[0, 0], [1, 1]]\ncolour: red\n"}),
    case("yaml-columns-not-names", "y.yaml -c moves.yaml", "y.yaml", "columns",
         files={"y.yaml": "columns: [x, 1]\npoints: [[0, 0], [1, 1]]\n"}),
    case("yaml-ragged-point", "y.yaml -c moves.yaml", "y.yaml:4", "points[1]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - [1, 0, 3]\n  - [2, 1]\n"}),
    case("yaml-point-not-a-list", "y.yaml -c moves.yaml", "y.yaml", "points[1]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - 5\n  - [2, 1]\n"}),
    case("yaml-boolean-number", "y.yaml -c moves.yaml", "y.yaml:4", "points[1][0]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - [true, 1]\n  - [2, 1]\n"}),
    case("yaml-null-number", "y.yaml -c moves.yaml", "y.yaml:4", "points[1][0]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - [~, 1]\n  - [2, 1]\n"}),
    case("yaml-inf", "y.yaml -c moves.yaml", "y.yaml:4", "points[1][1]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - [1, .inf]\n  - [2, 1]\n"}),
    case("yaml-overflow", "y.yaml -c moves.yaml", "y.yaml:4", "points[1][1]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - [1, 1.0e+309]\n"}),
    case("yaml-nan", "y.yaml -c moves.yaml", "y.yaml:4", "points[1][1]",
         files={"y.yaml": "columns: [x, y]\npoints:\n  - [0, 0]\n  - [1, .nan]\n"}),
    case("yaml-one-point", "y.yaml -c moves.yaml", "y.yaml",
         files={"y.yaml": "columns: [x, y]\npoints: [[0, 0]]\n"}),
    case("yaml-times-wrong-length", "y.yaml -c moves.yaml", "y.yaml", "'t'",
         files={"y.yaml": "columns: [x, y]\nt: [0, 1]\npoints: [[0, 0], [1, 1], [2, 2]]\n"}),
    case("yaml-times-decrease", "y.yaml -c moves.yaml", "y.yaml",
         files={"y.yaml": "columns: [x, y]\nt: [0, 2, 1]\npoints: [[0, 0], [1, 1], [2, 2]]\n"}),
    case("yaml-t-and-time", "y.yaml -c moves.yaml", "y.yaml", "time",
         files={"y.yaml": "columns: [x, y]\nt: [0, 1]\ntime: [5, 6]\npoints: [[0, 0], [1, 1]]\n"}),
    case("yaml-duplicate-key", "y.yaml -c moves.yaml", "y.yaml:3", "points",
         files={"y.yaml": "columns: [x, y]\npoints: [[0, 0], [1, 1]]\npoints: [[5, 5], [6, 6]]\n"}),
    case("yaml-syntax-error", "y.yaml -c moves.yaml", "y.yaml:",
         files={"y.yaml": "columns: [x, y\npoints: [[0, 0], [1, 1]]\n"}),
]

CONSTRAINT_CASES = [
    case("constraints-missing", "traj.csv -c nope.yaml", "nope.yaml"),
    case("constraints-empty-file", C, "c.yaml", files={"c.yaml": ""}),
    case("constraints-directory", "traj.csv -c cdir", "cdir", files={"cdir": None}),
    case("constraints-non-utf8", C, "c.yaml", files={"c.yaml": b"constraints: [\xff]\n"}),
    case("index-too-large", C, "c.yaml:4", "constraints[1]", "30",
         files={"c.yaml": constraints(entry("index", 0), entry("index", 30))}, sub=True),
    case("index-too-negative", C, "c.yaml:4", "constraints[1]", "-31",
         files={"c.yaml": constraints(entry("index", 0), entry("index", -31))}),
    case("index-huge", C, "c.yaml:2", "constraints[0]",
         files={"c.yaml": constraints(entry("index", 10**30))}),
    case("conflicting-duplicates", C, "c.yaml:4", "constraints[1]", "constraints[0]",
         files={"c.yaml": constraints(entry("index", 5), entry("index", 5, vector="[2.0, 2.0]"))}),
    case("conflicting-last-and-minus-one", C, "c.yaml:4", "constraints[1]",
         files={"c.yaml": constraints(entry("index", N - 1), entry("index", -1, vector="[2, 2]"))}),
    case("conflicting-999-and-minus-one", "big.csv -c c.yaml", "c.yaml:4", "constraints[1]",
         "999", files={"big.csv": BIG, "c.yaml": constraints(
             entry("index", 999), entry("index", -1, vector="[2.0, 2.0]"))}),
    case("conflicting-offset-and-position", C, "c.yaml:4", "constraints[1]",
         files={"c.yaml": constraints(entry("index", 0, vector="[0.0, 0.0]"),
                                      entry("index", 0, "offset", "[1.0, 0.0]"))}),
    case("conflicting-weights", C, "c.yaml:", "weight",
         files={"c.yaml": constraints(entry("index", 3),
                                      entry("index", 3, extra="    weight: 2.0\n"))}),
    case("too-many-coordinates", C, "c.yaml:2", "constraints[0]", "3",
         files={"c.yaml": constraints(entry("index", 0, vector="[1, 2, 3]"))}),
    case("too-few-coordinates", C, "c.yaml:2", "constraints[0]",
         files={"c.yaml": constraints(entry("index", 0, vector="[1]"))}),
    case("offset-wrong-dimension", C, "c.yaml:2", "constraints[0]",
         files={"c.yaml": constraints(entry("index", 0, "offset", "[1, 2, 3]"))}),
    case("empty-constraint-list", C, "c.yaml", files={"c.yaml": "constraints: []\n"}),
    case("null-constraint-list", C, "c.yaml", files={"c.yaml": "constraints:\n"}),
    case("time-without-time-column", C, "c.yaml:2", "constraints[0]", "time",
         files={"c.yaml": constraints(entry("time", 1.0))}),
    case("time-out-of-range", "timed.csv -c c.yaml", "c.yaml:2", "constraints[0]", "99",
         files={"c.yaml": constraints(entry("time", 99.0))}),
    case("time-not-a-number", "timed.csv -c c.yaml", "c.yaml:2", "constraints[0]",
         files={"c.yaml": constraints(entry("time", '"soon"'))}),
    case("top-level-list-of-numbers", C, "c.yaml", files={"c.yaml": "[1, 2, 3]\n"}),
    case("top-level-scalar", C, "c.yaml", files={"c.yaml": "42\n"}),
    case("top-level-string", C, "c.yaml", files={"c.yaml": "just some words\n"}),
    case("no-constraints-key", C, "c.yaml", "constraints",
         files={"c.yaml": "moves:\n  - {index: 0, position: [1, 1]}\n"}),
    case("unknown-top-key", C, "c.yaml:4", "extra",
         files={"c.yaml": constraints(entry("index", 0)) + "extra: 1\n"}),
    case("constraints-is-a-mapping", C, "c.yaml", "constraints",
         files={"c.yaml": "constraints: {index: 0, position: [1, 1]}\n"}),
    case("entry-is-a-number", C, "c.yaml", "constraints[0]",
         files={"c.yaml": "constraints:\n  - 5\n"}),
    case("unknown-entry-key", C, "c.yaml:2", "constraints[0]", "colour",
         files={"c.yaml": constraints(entry("index", 0, extra="    colour: red\n"))}),
    case("missing-index-and-time", C, "c.yaml:2", "constraints[0]",
         files={"c.yaml": "constraints:\n  - position: [1, 1]\n"}),
    case("both-index-and-time", "timed.csv -c c.yaml", "c.yaml:2", "constraints[0]",
         files={"c.yaml": constraints(entry("index", 0, extra="    time: 1.0\n"))}),
    case("missing-position", C, "c.yaml:2", "constraints[0]",
         files={"c.yaml": "constraints:\n  - index: 0\n"}),
    case("both-position-and-offset", C, "c.yaml:2", "constraints[0]",
         files={"c.yaml": constraints(entry("index", 0, extra="    offset: [0, 0]\n"))}),
    case("index-string", C, "c.yaml:2", "constraints[0]", "index",
         files={"c.yaml": constraints(entry("index", '"3"'))}),
    case("index-fraction", C, "c.yaml:2", "constraints[0]", "1.5",
         files={"c.yaml": constraints(entry("index", 1.5))}),
    case("index-boolean", C, "c.yaml:2", "constraints[0]", "index",
         files={"c.yaml": constraints(entry("index", "true"))}),
    case("index-null", C, "c.yaml:2", "constraints[0]", "index",
         files={"c.yaml": constraints(entry("index", "~"))}),
    case("position-scalar", C, "c.yaml:2", "constraints[0]", "position",
         files={"c.yaml": constraints(entry("index", 0, vector="5"))}),
    case("position-empty", C, "c.yaml:2", "constraints[0]", "position",
         files={"c.yaml": constraints(entry("index", 0, vector="[]"))}),
    case("position-boolean", C, "c.yaml:2", "constraints[0]", "position[1]",
         files={"c.yaml": constraints(entry("index", 0, vector="[1, false]"))}),
    case("position-nested-list", C, "c.yaml:2", "constraints[0]", "position[0]",
         files={"c.yaml": constraints(entry("index", 0, vector="[[1], 1]"))}),
    case("position-nan", C, "c.yaml:2", "constraints[0]", "position[0]",
         files={"c.yaml": constraints(entry("index", 0, vector="[.nan, 1]"))}),
    case("offset-inf", C, "c.yaml:2", "constraints[0]", "offset[1]",
         files={"c.yaml": constraints(entry("index", 0, "offset", "[0, -.inf]"))}),
    case("position-overflow", C, "c.yaml:2", "constraints[0]", "position[0]",
         files={"c.yaml": constraints(entry("index", 0, vector="[1.0e+400, 1]"))}),
    case("weight-zero", C, "c.yaml:2", "constraints[0]", "weight",
         files={"c.yaml": constraints(entry("index", 0, extra="    weight: 0\n"))}),
    case("weight-negative", C, "c.yaml:2", "constraints[0]", "weight",
         files={"c.yaml": constraints(entry("index", 0, extra="    weight: -1.0\n"))}),
    case("weight-boolean", C, "c.yaml:2", "constraints[0]", "weight",
         files={"c.yaml": constraints(entry("index", 0, extra="    weight: yes\n"))}),
    case("weight-string", C, "c.yaml:2", "constraints[0]", "weight",
         files={"c.yaml": constraints(entry("index", 0, extra="    weight: heavy\n"))}),
    case("align-not-a-list", C, "c.yaml", "align",
         files={"c.yaml": constraints(entry("index", 0)) + "align: 0\n"}),
    case("align-empty", C, "c.yaml", "align",
         files={"c.yaml": constraints(entry("index", 0)) + "align: []\n"}),
    case("align-unconstrained-sample", C, "c.yaml", "align", "7",
         files={"c.yaml": constraints(entry("index", 0)) + "align: [7]\n"}),
    case("align-out-of-range", C, "c.yaml", "align",
         files={"c.yaml": constraints(entry("index", 0)) + "align: [500]\n"}),
    case("duplicate-entry-key", C, "c.yaml:", "index",
         files={"c.yaml": "constraints:\n  - index: 0\n    position: [1, 1]\n    index: 5\n"}),
    case("duplicate-top-key", C, "c.yaml:", "constraints",
         files={"c.yaml": constraints(entry("index", 0)) + constraints(entry("index", 5))}),
    case("constraints-syntax-error", C, "c.yaml:",
         files={"c.yaml": "constraints:\n  - index: 0\n  position: [0\n"}),
    case("anchor-recursion", C, "c.yaml", files={"c.yaml": "constraints: &a\n  - *a\n"}),
    # CSV constraints
    case("csv-no-index-column", "traj.csv -c c.csv", "c.csv:1", "index",
         files={"c.csv": "x,y\n1,1\n"}),
    case("csv-ragged", "traj.csv -c c.csv", "c.csv:3",
         files={"c.csv": "index,x,y\n0,1,1\n5,1\n"}),
    case("csv-non-numeric", "traj.csv -c c.csv", "c.csv:2", "'y'",
         files={"c.csv": "index,x,y\n0,1,abc\n"}),
    case("csv-fractional-index", "traj.csv -c c.csv", "c.csv:2", "index",
         files={"c.csv": "index,x,y\n2.5,1,1\n"}),
    case("csv-nan", "traj.csv -c c.csv", "c.csv:2", "'x'",
         files={"c.csv": "index,x,y\n0,nan,1\n"}),
    case("csv-out-of-range", "traj.csv -c c.csv", "c.csv:2", "30",
         files={"c.csv": "index,x,y\n30,1,1\n"}),
    case("csv-wrong-dimension", "traj.csv -c c.csv", "c.csv:1", "'y'",
         files={"c.csv": "index,x\n0,1\n"}),
    case("csv-conflict", "traj.csv -c c.csv", "c.csv:3",
         files={"c.csv": "index,x,y\n4,1,1\n4,2,2\n"}),
    case("csv-unknown-coordinate-names", "traj.csv -c c.csv", "c.csv", "'a'",
         files={"c.csv": "index,a,b\n0,1,1\n-1,2,2\n"}),
]

OBJECT_TAGS = [
    '!!python/object/apply:os.system ["touch PWNED"]',
    "!!python/object/new:os.system [touch PWNED]",
    "!!python/name:os.system",
    "!!python/object/apply:subprocess.call [[touch, PWNED]]",
]

TAG_CASES = [
    *[case(f"tag-in-constraints-{i}", C, "c.yaml",
           files={"c.yaml": f"constraints:\n  - index: 0\n    position: {tag}\n"})
      for i, tag in enumerate(OBJECT_TAGS)],
    case("tag-top-level-constraints", C, "c.yaml:1", files={"c.yaml": OBJECT_TAGS[0] + "\n"}),
    case("tag-in-trajectory", "y.yaml -c moves.yaml", "y.yaml:2",
         files={"y.yaml": f"columns: [x, y]\npoints: {OBJECT_TAGS[0]}\n"}),
    case("tag-in-config", f"{T} --config p.yaml", "p.yaml:2",
         files={"p.yaml": f"stages: [align, laplace]\nlaplace: {OBJECT_TAGS[0]}\n"}),
]

OUTPUT_CASES = [
    case("output-is-input", f"{T} -o traj.csv", "traj.csv", sub=True),
    case("output-is-input-dot-slash", f"{T} -o ./traj.csv", "traj.csv"),
    case("output-is-input-via-folder", f"{T} -o sub/../traj.csv", "traj.csv",
         files={"sub": None}),
    case("output-is-input-absolute", [], "traj.csv"),  # args filled in by the test
    case("output-is-symlink-to-input", f"{T} -o link.csv", "link.csv",
         files={"link.csv": ("symlink", "traj.csv")}),
    case("input-is-symlink-to-output", "link.csv -c moves.yaml -o traj.csv", "traj.csv",
         files={"link.csv": ("symlink", "traj.csv")}),
    case("output-is-constraints", f"{T} -o moves.yaml", "moves.yaml"),
    case("output-is-config", f"{T} --config p.yaml -o p.yaml", "p.yaml",
         files={"p.yaml": "stages: [align, laplace]\n"}),
    case("output-folder-missing", f"{T} -o nodir/out.csv", "nodir"),
    case("output-is-a-folder", f"{T} -o adir", "adir", files={"adir": None},
         forbidden=(".tmp", "np.float64")),
]

PIPELINE_CASES = [
    case("config-missing", f"{T} --config nope.yaml", "nope.yaml"),
    case("config-unknown-stage", f"{T} --config p.yaml", "p.yaml", "bogus",
         files={"p.yaml": "stages: [align, bogus]\n"}),
    case("config-unknown-key", f"{T} --config p.yaml", "p.yaml", "colour",
         files={"p.yaml": "stages: [align, laplace]\ncolour: red\n"}),
    case("config-unknown-param", f"{T} --config p.yaml", "p.yaml:2", "laplace.bogus",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {bogus: 1}\n"}),
    case("config-omega-string", f"{T} --config p.yaml", "p.yaml:2", "omega",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {omega: big}\n"}),
    case("config-omega-boolean", f"{T} --config p.yaml", "p.yaml:2", "omega",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {omega: true}\n"}),
    case("config-omega-negative", f"{T} --config p.yaml", "p.yaml:2", "omega",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {hard: false, omega: -1.0}\n"}),
    case("config-hard-number", f"{T} --config p.yaml", "p.yaml:2", "hard",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {hard: 1}\n"}),
    case("config-weights-bad-choice", f"{T} --config p.yaml", "p.yaml:2", "weights",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {weights: cotangent}\n"}),
    case("config-weights-number", f"{T} --config p.yaml", "p.yaml:2", "weights",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {weights: 1}\n"}),
    case("config-scale-string", f"{T} --config p.yaml", "p.yaml", "scale",
         files={"p.yaml": "stages: [align, laplace]\nalign: {scale: 'no'}\n"}),
    case("config-stages-number", f"{T} --config p.yaml", "p.yaml", "stages",
         files={"p.yaml": "stages: 3\n"}),
    case("config-stages-item-number", f"{T} --config p.yaml", "p.yaml", "stages",
         files={"p.yaml": "stages: [align, 3]\n"}),
    case("config-stages-empty", f"{T} --config p.yaml", "p.yaml",
         files={"p.yaml": "stages: []\n"}),
    case("config-stage-twice", f"{T} --config p.yaml", "p.yaml", "align",
         files={"p.yaml": "stages: [align, align, laplace]\n"}),
    case("config-section-not-mapping", f"{T} --config p.yaml", "p.yaml", "laplace",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: 5\n"}),
    case("config-is-a-list", f"{T} --config p.yaml", "p.yaml",
         files={"p.yaml": "- align\n- laplace\n"}),
    case("config-retime-not-last", f"{T} --config p.yaml", "p.yaml", "retime",
         files={"p.yaml": "stages: [align, retime, laplace]\n"}),
    case("config-duplicate-key", f"{T} --config p.yaml", "p.yaml:", "laplace",
         files={"p.yaml": "stages: [align, laplace]\nlaplace: {omega: 1.0}\n"
                          "laplace: {omega: 2.0}\n"}),
    case("ends-free-one-constraint", "traj.csv -c one.yaml --ends free", "one.yaml",
         files={"one.yaml": ONE_MOVE}, sub=True),
    case("ends-free-one-constraint-laplace-only",
         "traj.csv -c one.yaml --ends free --stages laplace", "one.yaml",
         files={"one.yaml": ONE_MOVE}),
]

USAGE_CASES = [
    case("unknown-option", f"{T} --bogus", "--bogus", code=2, sub=True),
    case("no-trajectory", "-c moves.yaml", "TRAJECTORY", code=2),
    case("extra-argument", f"{T} more.csv", "more.csv", code=2),
    case("constraints-without-value", "traj.csv -c", "-c", code=2),
    case("bad-format", f"{T} --format json", "--format", code=2),
    case("bad-output-format", f"{T} --output-format xml", "--output-format", code=2),
    case("precision-zero", f"{T} --precision 0", "--precision", code=2),
    case("precision-too-large", f"{T} --precision 18", "--precision", code=2),
    case("precision-text", f"{T} --precision six", "--precision", code=2),
    case("omega-text", f"{T} --soft --omega heavy", "--omega", code=2),
    case("weights-bad", f"{T} --weights cotangent", "--weights", code=2),
    case("ends-bad", f"{T} --ends loose", "--ends", code=2),
    case("omega-negative", f"{T} --soft --omega -1", "--omega", code=2, sub=True),
    case("omega-zero", f"{T} --soft --omega 0", "--omega", code=2),
    case("omega-nan", f"{T} --soft --omega nan", "--omega", code=2),
    case("omega-inf", f"{T} --soft --omega inf", "--omega", code=2),
    case("stages-unknown", f"{T} --stages align,bogus", "--stages", "bogus", code=2),
    case("stages-empty", f"{T} --stages ,", "--stages", code=2),
]

ALL_CASES = TRAJECTORY_CASES + CONSTRAINT_CASES + TAG_CASES + OUTPUT_CASES + PIPELINE_CASES \
    + USAGE_CASES


def prepare(c: Case, folder: Path) -> list[str]:
    files = {k: v for k, v in c.files.items() if not isinstance(v, tuple)}
    populate(folder, files)
    for name, value in c.files.items():
        if isinstance(value, tuple) and value[0] == "symlink":
            os.symlink(value[1], folder / name)
    if c.id == "output-is-input-absolute":
        return ["traj.csv", "-c", "moves.yaml", "-o", str(folder / "traj.csv")]
    return list(c.args)


@pytest.mark.parametrize("c", ALL_CASES, ids=lambda c: c.id)
def test_bad_input_in_process(c: Case, tmp_path):
    args = prepare(c, tmp_path)
    if "-o" not in args and c.code == 1:
        args += ["-o", "out.csv"]  # an existing output file that must stay untouched
    before = snapshot(tmp_path)
    outcome = run_inprocess(args, tmp_path)
    check_failure(outcome, c.code, c.needles, c.forbidden)
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("c", [c for c in ALL_CASES if c.subprocess], ids=lambda c: c.id)
def test_bad_input_subprocess(c: Case, tmp_path):
    """The same contract from the real command, writing to stdout unless -o is given."""
    args = prepare(c, tmp_path)
    before = snapshot(tmp_path)
    outcome = run_subprocess(args, tmp_path)
    check_failure(outcome, c.code, c.needles, c.forbidden)
    assert snapshot(tmp_path) == before


def test_bad_input_to_a_new_output_file_creates_nothing(tmp_path):
    populate(tmp_path, {"r.csv": "x,y\n0,0\n1,0,3\n"})
    before = snapshot(tmp_path)
    outcome = run_subprocess(["r.csv", "-c", "moves.yaml", "-o", "fresh.csv"], tmp_path)
    check_failure(outcome, 1, ["r.csv:3"])
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "fresh.csv").exists()


@pytest.mark.parametrize("where", ["constraints", "trajectory"])  # config: in-process cases
def test_object_tags_are_refused_and_never_run(where, tmp_path):
    tag = '!!python/object/apply:os.system ["echo pwned; touch PWNED"]'
    files = {"c.yaml": MOVES, "y.yaml": csv_to_yaml(TRAJ), "p.yaml": "stages: [align]\n"}
    if where == "constraints":
        files["c.yaml"] = f"constraints: {tag}\n"
    elif where == "trajectory":
        files["y.yaml"] = f"columns: [x, y]\npoints: {tag}\n"
    else:
        files["p.yaml"] = f"stages: {tag}\n"
    populate(tmp_path, files)
    before = snapshot(tmp_path)
    outcome = run_subprocess(["y.yaml", "-c", "c.yaml", "--config", "p.yaml"], tmp_path)
    name = {"constraints": "c.yaml", "trajectory": "y.yaml", "config": "p.yaml"}[where]
    check_failure(outcome, 1, [name])
    assert not (tmp_path / "PWNED").exists()
    assert snapshot(tmp_path) == before


def test_no_constraints_at_all_is_explained(tmp_path):
    populate(tmp_path, {})
    outcome = run_inprocess(["traj.csv", "-o", "out.csv"], tmp_path)
    message = check_failure(outcome, 1)  # the inputs' problem, not a usage error
    # The user has to learn that constraints are missing and how to give them.
    assert "constraint" in message
    assert any(s in message for s in ("-c", "--constraints", "traj.csv")), message
    assert (tmp_path / "out.csv").read_bytes() == SENTINEL


def test_time_error_names_the_line(tmp_path):
    """A non-increasing time is a bad cell of one CSV line: name that line."""
    populate(tmp_path, {"nt.csv": "t,x,y\n0,0,0\n1,1,0\n1,2,1\n3,3,1\n"})
    message = check_failure(run_inprocess(["nt.csv", "-c", "moves.yaml"], tmp_path), 1)
    assert "nt.csv:4" in message


def test_exponent_numbers_without_a_dot_are_numbers(tmp_path):
    """YAML 1.1 reads ``1e3`` as text; laptraj reads it as the number 1000 (YAML 1.2)."""
    populate(tmp_path, {"c.yaml": constraints(entry("index", 0, vector="[1e3, 1]"))})
    outcome = run_inprocess(["traj.csv", "-c", "c.yaml"], tmp_path)
    assert outcome.code == 0, outcome.stderr
    assert parse_csv(outcome.stdout)[1][0] == [1000.0, 1.0]


def test_csv_constraints_are_matched_by_column_name(tmp_path):
    """``index,y,x`` gives y then x: the targets must not be swapped."""
    populate(tmp_path, {"c.csv": "index,y,x\n0,1.0,0.0\n-1,2.0,9.0\n"})
    outcome = run_inprocess(["traj.csv", "-c", "c.csv"], tmp_path)
    assert outcome.code == 0, outcome.stderr
    header, rows = parse_csv(outcome.stdout)
    assert header == ["x", "y"]
    assert rows[0] == [0.0, 1.0] and rows[-1] == [9.0, 2.0]


# ----------------------------------------------------------------- stdin


def test_stdin_good(tmp_path):
    populate(tmp_path, {})
    piped = run_subprocess(["-", "-c", "moves.yaml"], tmp_path, stdin=TRAJ.encode())
    assert piped.code == 0, piped.stderr
    assert piped.stderr == ""
    direct = run_inprocess(["traj.csv", "-c", "moves.yaml"], tmp_path)
    assert piped.stdout == direct.stdout


def test_stdin_yaml_with_format(tmp_path):
    populate(tmp_path, {})
    piped = run_inprocess(["-", "-c", "moves.yaml", "--format", "yaml"], tmp_path,
                          stdin=csv_to_yaml(TRAJ))
    assert piped.code == 0, piped.stderr
    assert piped.stderr == ""
    assert piped.stdout.startswith("columns: [x, y]\npoints:\n")


@pytest.mark.parametrize("data, needles", [
    (b"x,y\n0,0\n1,abc\n", ["<stdin>:3", "'y'"]),
    (b"x,y\n0,0\n\xff\xfe\n", ["<stdin>", "UTF-8"]),
], ids=["non-numeric", "non-utf8"])
def test_stdin_bad(data, needles, tmp_path):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    outcome = run_subprocess(["-", "-c", "moves.yaml"], tmp_path, stdin=data)
    check_failure(outcome, 1, needles)
    assert snapshot(tmp_path) == before


def test_stdin_empty(tmp_path):
    populate(tmp_path, {})
    check_failure(run_inprocess(["-", "-c", "moves.yaml"], tmp_path, stdin=""), 1, ["<stdin>"])


def test_stdin_for_two_inputs_is_refused(tmp_path):
    populate(tmp_path, {})
    outcome = run_subprocess(["-", "-c", "-"], tmp_path, stdin=TRAJ.encode())
    message = check_failure(outcome, 2)  # a usage error
    # Refused up front, not discovered by reading one stream for both files.
    assert "stdin" in message or "'-'" in message, message
    assert "column" not in message and "empty" not in message, message


def test_shell_pipeline(tmp_path):
    populate(tmp_path, {"demo.csv": TRAJ})
    command = (f"cat demo.csv | {shlex.quote(sys.executable)} -m laptraj_cli.main edit - "
               f"-c moves.yaml > piped.csv")
    proc = subprocess.run(command, shell=True, cwd=tmp_path, capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == b""
    direct = run_inprocess(["demo.csv", "-c", "moves.yaml", "-o", "direct.csv"], tmp_path)
    assert direct.code == 0 and direct.stdout == "" and direct.stderr == ""
    assert (tmp_path / "piped.csv").read_bytes() == (tmp_path / "direct.csv").read_bytes()
    assert_finite_result(parse_csv((tmp_path / "piped.csv").read_text()), curve(), MOVES_PAIRS)


# ------------------------------------------------------ positive properties


def parse_csv(text: str) -> tuple[list[str], list[list[float]]]:
    lines = [line for line in text.splitlines() if line]
    return lines[0].split(","), [[float(v) for v in line.split(",")] for line in lines[1:]]


def csv_to_yaml(text: str) -> str:
    header, rows = parse_csv(text)
    body = "".join(f"  - [{', '.join(repr(v) for v in row)}]\n" for row in rows)
    return f"columns: [{', '.join(header)}]\npoints:\n{body}"


MOVES_PAIRS = [(0, [1.0, 1.0]), (N - 1, [9.0, 2.0])]


def assert_finite_result(parsed, reference, pairs, coordinates=None):
    """Finite, same shape as ``reference``, hard constraints met to 1e-12."""
    header, rows = parsed
    table = np.array(rows, dtype=float)
    assert table.shape == np.shape(reference)
    assert np.all(np.isfinite(table))
    cols = coordinates if coordinates is not None else slice(None)
    for i, target in pairs:
        np.testing.assert_allclose(table[i, cols], target, rtol=0, atol=1e-12)
    return table


def test_columns_and_order_are_kept_with_time_in_the_middle(tmp_path):
    times = np.linspace(0.0, 1.45, N)
    points = curve()
    text = "y,time,x\n" + "".join(
        f"{p[1]!r},{t!r},{p[0]!r}\n" for p, t in zip(points.tolist(), times.tolist(), strict=True))
    populate(tmp_path, {"m.csv": text,
                        "c.yaml": "constraints:\n  - {index: 0, position: [2.0, 3.0]}\n"
                                  "  - {index: -1, position: [0.5, 8.0]}\n"})
    outcome = run_inprocess(["m.csv", "-c", "c.yaml"], tmp_path)
    assert outcome.code == 0, outcome.stderr
    header, rows = parse_csv(outcome.stdout)
    assert header == ["y", "time", "x"]
    table = np.array(rows)
    assert table[:, 1].tolist() == times.tolist()  # the time column is copied exactly
    assert table[0].tolist() == [2.0, times[0], 3.0]  # positions are given as (y, x)
    assert table[-1].tolist() == [0.5, times[-1], 8.0]


def test_output_is_deterministic(tmp_path):
    rng = np.random.default_rng(7)
    points = np.cumsum(rng.normal(size=(150, 3)), axis=0)
    populate(tmp_path, {"r.csv": csv_text(points, ["a", "b", "c"]),
                        "c.yaml": "constraints:\n  - {index: 0, position: [1, 2, 3]}\n"
                                  "  - {index: 70, offset: [0.5, -0.5, 0.25]}\n"
                                  "  - {index: -1, position: [-4, 5, 6]}\n"})
    first = run_subprocess(["r.csv", "-c", "c.yaml", "-o", "one.csv", "--weights", "scale"],
                           tmp_path)
    second = run_subprocess(["r.csv", "-c", "c.yaml", "-o", "two.csv", "--weights", "scale"],
                            tmp_path)
    assert first.code == second.code == 0, first.stderr + second.stderr
    assert first.stderr == second.stderr == ""
    one = (tmp_path / "one.csv").read_bytes()
    assert one == (tmp_path / "two.csv").read_bytes()
    assert_finite_result(parse_csv(one.decode()), points, [(0, [1, 2, 3]), (149, [-4, 5, 6])])


def test_precision(tmp_path):
    populate(tmp_path, {})
    exact = run_inprocess(["traj.csv", "-c", "moves.yaml"], tmp_path)
    short = run_inprocess(["traj.csv", "-c", "moves.yaml", "--precision", "6"], tmp_path)
    assert exact.code == short.code == 0, exact.stderr + short.stderr
    header, rows = parse_csv(short.stdout)
    assert header == ["x", "y"]
    for line in short.stdout.splitlines()[1:]:
        for cell in line.split(","):
            mantissa = cell.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
            assert len(mantissa) <= 6, cell
    np.testing.assert_allclose(rows, parse_csv(exact.stdout)[1], rtol=1e-5, atol=1e-12)
    yaml_out = run_inprocess(["traj.csv", "-c", "moves.yaml", "--precision", "6",
                              "--output-format", "yaml"], tmp_path)
    assert yaml_out.code == 0, yaml_out.stderr
    assert yaml_out.stdout.startswith("columns: [x, y]\npoints:\n")


def test_successful_run_writes_only_the_output_file(tmp_path):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    outcome = run_inprocess(["traj.csv", "-c", "moves.yaml", "-o", "out.csv"], tmp_path)
    assert outcome.code == 0 and outcome.stdout == "" and outcome.stderr == "", outcome
    after = snapshot(tmp_path)
    assert set(after) == set(before)
    assert {k for k in after if after[k] != before[k]} == {"out.csv"}


# ----------------------------------------- degenerate but valid: no NaN

STANDSTILL = "x,y\n0,0\n1,0\n1,0\n1,0\n2,1\n2,1\n3,1\n3,1\n"
STANDSTILL_MOVES = ("constraints:\n  - {index: 0, position: [0, 1]}\n"
                    "  - {index: 2, position: [1, 2]}\n  - {index: -1, position: [3, 3]}\n")
PINCH = ("constraints:\n  - {index: 0, position: [5, 5]}\n  - {index: 3, position: [5, 5]}\n"
         "  - {index: -1, position: [5, 5]}\n")
LINE3 = csv_text(np.outer(np.linspace(0, 3, 12), [1.0, 1.0, 1.0]), ["x", "y", "z"])
CURVE3 = csv_text(curve(12, 3), ["x", "y", "z"])
CURVE5 = csv_text(curve(20, 5), list("abcde"))
FLAT = "x,y\n1,1\n1,1\n1,1\n1,1\n1,1\n"

DEGENERATE = [
    ("standstill", STANDSTILL, STANDSTILL_MOVES, [(0, [0, 1]), (2, [1, 2]), (7, [3, 3])]),
    ("all-targets-at-one-point", STANDSTILL, PINCH, [(0, [5, 5]), (3, [5, 5]), (7, [5, 5])]),
    ("two-constraints-3d", CURVE3,
     "constraints:\n  - {index: 0, position: [1, 1, 1]}\n  - {index: -1, position: [2, 5, 3]}\n",
     [(0, [1, 1, 1]), (11, [2, 5, 3])]),
    ("collinear-3d-constraints", CURVE3,
     "constraints:\n  - {index: 0, position: [0, 0, 0]}\n  - {index: 5, position: [1, 1, 1]}\n"
     "  - {index: -1, position: [3, 3, 3]}\n",
     [(0, [0, 0, 0]), (5, [1, 1, 1]), (11, [3, 3, 3])]),
    ("straight-line-reversed", LINE3,
     "constraints:\n  - {index: 0, position: [0, 0, 0]}\n  - {index: -1, position: [-3, -3, -3]}\n",
     [(0, [0, 0, 0]), (11, [-3, -3, -3])]),
    ("straight-line-along-itself", LINE3,
     "constraints:\n  - {index: 0, position: [0, 0, 1]}\n  - {index: 4, offset: [0, 0, 1]}\n"
     "  - {index: -1, position: [3, 3, 4]}\n",
     [(0, [0, 0, 1]), (11, [3, 3, 4])]),
    ("one-dimension", "x\n0\n1\n1\n3\n4\n",
     "constraints:\n  - {index: 0, position: [1]}\n  - {index: -1, position: [5]}\n",
     [(0, [1]), (4, [5])]),
    ("one-dimension-flat", "x\n0\n0\n0\n",
     "constraints:\n  - {index: 0, position: [1]}\n  - {index: -1, position: [5]}\n",
     [(0, [1]), (2, [5])]),
    ("five-dimensions", CURVE5,
     "constraints:\n  - {index: 0, position: [1, 1, 1, 1, 1]}\n"
     "  - {index: 7, offset: [0, 0, 1, 0, 0]}\n  - {index: -1, position: [5, 5, 5, 5, 5]}\n",
     [(0, [1] * 5), (19, [5] * 5)]),
    ("all-samples-identical", FLAT,
     "constraints:\n  - {index: 0, position: [0, 1]}\n  - {index: -1, position: [3, 2]}\n",
     [(0, [0, 1]), (4, [3, 2])]),
    ("two-samples", "x,y\n1,1\n1,1\n",
     "constraints:\n  - {index: 0, position: [0, 1]}\n  - {index: 1, position: [3, 2]}\n",
     [(0, [0, 1]), (1, [3, 2])]),
    ("single-constraint", STANDSTILL, "constraints:\n  - {index: 3, position: [7, 7]}\n",
     [(3, [7, 7])]),
]


OPTIONS = {
    "default": [],
    "scale": ["--weights", "scale"],
    "soft": ["--soft", "--omega", "1e6"],
    "soft-scale-free": ["--soft", "--omega", "1e6", "--weights", "scale", "--ends", "free"],
    "free-noscale": ["--ends", "free", "--no-scale"],
    "laplace-only-scale": ["--stages", "laplace", "--weights", "scale"],
}
# --ends free needs two constraints (one is an error case above).
DEGENERATE_RUNS = [
    pytest.param(*d, OPTIONS[o], id=f"{d[0]}-{o}")
    for d in DEGENERATE for o in OPTIONS if len(d[3]) >= 2 or "free" not in OPTIONS[o]
]


@pytest.mark.parametrize("name, trajectory, moves, pairs, options", DEGENERATE_RUNS)
def test_degenerate_inputs_give_finite_output(name, trajectory, moves, pairs, options, tmp_path):
    populate(tmp_path, {"d.csv": trajectory, "d.yaml": moves})
    outcome = run_inprocess(["d.csv", "-c", "d.yaml", *options], tmp_path)
    assert outcome.code == 0, outcome.stderr
    assert outcome.stderr == ""
    header, rows = parse_csv(outcome.stdout)
    assert header == trajectory.splitlines()[0].split(",")
    reference = np.array(parse_csv(trajectory)[1])
    if "--soft" in options:
        table = assert_finite_result((header, rows), reference, [])
        for i, target in pairs:
            np.testing.assert_allclose(table[i], target, atol=1e-3)
    else:
        assert_finite_result((header, rows), reference, pairs)


def test_csv_with_bom_comments_and_crlf(tmp_path):
    plain = "t,x,y\n" + "".join(
        f"{0.1 * i!r},{p[0]!r},{p[1]!r}\n" for i, p in enumerate(curve().tolist()))
    lines = plain.splitlines()
    fancy = "\ufeff# a recorded demo\r\n# units: mm\r\n" + lines[0] + "\r\n"
    for k, line in enumerate(lines[1:]):
        fancy += line + ("  # a note\r\n" if k == 3 else "\r\n")
        if k == 10:
            fancy += "# a comment between samples\r\n\r\n"
    populate(tmp_path, {"plain.csv": plain, "fancy.csv": fancy})
    a = run_inprocess(["plain.csv", "-c", "moves.yaml"], tmp_path)
    b = run_inprocess(["fancy.csv", "-c", "moves.yaml"], tmp_path)
    assert a.code == b.code == 0, a.stderr + b.stderr
    assert b.stderr == ""
    assert a.stdout == b.stdout
    assert b.stdout.startswith("t,x,y\n")  # no BOM, LF line endings


def test_yaml_trajectory_with_times(tmp_path):
    times = np.linspace(0.0, 2.9, N)
    body = "".join(f"  - [{p[0]!r}, {p[1]!r}]\n" for p in curve().tolist())
    text = f"columns: [x, y]\nt: [{', '.join(repr(t) for t in times.tolist())}]\npoints:\n{body}"
    populate(tmp_path, {"y.yaml": text,
                        "c.yaml": "constraints:\n  - {time: 0.0, position: [1.0, 1.0]}\n"
                                  "  - {time: 2.9, position: [9.0, 2.0]}\n"})
    yaml_out = run_inprocess(["y.yaml", "-c", "c.yaml"], tmp_path)
    csv_out = run_inprocess(["y.yaml", "-c", "c.yaml", "--output-format", "csv"], tmp_path)
    timed = run_inprocess(["timed.csv", "-c", "c.yaml"], tmp_path)
    assert yaml_out.code == csv_out.code == timed.code == 0, yaml_out.stderr + csv_out.stderr
    assert yaml_out.stdout.startswith("columns: [x, y]\nt: [")
    assert csv_out.stdout == timed.stdout  # same data, same result
    table = assert_finite_result(parse_csv(csv_out.stdout), np.zeros((N, 3)),
                                 MOVES_PAIRS, coordinates=[1, 2])
    assert table[:, 0].tolist() == times.tolist()
    assert all(math.isfinite(v) for v in table.ravel())

"""Golden-file tests of the command line.

Each folder ``tests/golden/<case>/`` holds the inputs, a file ``command``
with the arguments after ``laptraj`` (the output goes to stdout), and the
expected stdout in ``expected`` (any extension). Numbers are compared with a
tolerance; everything else exactly. ``pytest --update-golden`` rewrites the
expected files from the current code.

A command that runs ``arap`` ends an iterative non-convex descent: two runs
that differ only in the rounding of the linear algebra (another CPU's BLAS
kernels) stop at points of the same cost that differ along the cost's nearly
flat directions (measured: 1.4e-7 in positions of size 25, the eq-21 cost
equal to 16 digits). Such a case is compared by its numbers to
``FLAT_RTOL`` of the output's largest value and, unless it is retimed, by its
ARAP cost (to 1e-9 relative, through ``laptraj metrics``).
"""

from __future__ import annotations

import math
import shlex
from pathlib import Path

import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

GOLDEN = Path(__file__).resolve().parent.parent / "golden"
CASES = sorted(p.name for p in GOLDEN.iterdir() if (p / "command").is_file())
RTOL, ATOL = 1e-9, 1e-9
FLAT_RTOL = 1e-6


def expected_file(case: Path) -> Path:
    found = sorted(case.glob("expected*"))
    return found[0] if found else case / "expected.csv"


def tokens(text: str):
    for token in text.replace(",", " ").replace("[", " ").replace("]", " ").split():
        try:
            yield float(token)
        except ValueError:
            yield token


def same(actual: str, expected: str, rtol: float = RTOL, atol: float = ATOL) -> bool:
    a, e = list(tokens(actual)), list(tokens(expected))
    if len(a) != len(e):
        return False
    for x, y in zip(a, e, strict=True):
        if isinstance(x, float) and isinstance(y, float):
            if not math.isclose(x, y, rel_tol=rtol, abs_tol=atol):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("name", CASES)
def test_golden(name, request, monkeypatch, tmp_path):
    case = GOLDEN / name
    args = shlex.split((case / "command").read_text().strip())
    monkeypatch.chdir(case)
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.stderr
    target = expected_file(case)
    if request.config.getoption("--update-golden"):
        target.write_text(result.stdout)
        return
    assert target.exists(), f"no expected output in {case}; run pytest --update-golden"
    expected = target.read_text()
    if not runs_arap(args):
        assert same(result.stdout, expected), (
            f"output of `laptraj {' '.join(args)}` differs from {target.relative_to(GOLDEN)}"
        )
        return
    size = max(abs(x) for x in tokens(expected) if isinstance(x, float))
    assert same(result.stdout, expected, FLAT_RTOL, FLAT_RTOL * size), (
        f"output of `laptraj {' '.join(args)}` differs from {target.relative_to(GOLDEN)} "
        f"by more than {FLAT_RTOL:g} of its size {size:g}"
    )
    if "--retime" in args:
        return  # the metrics of a timed output are of its resampling, not of the edit
    got = tmp_path / f"actual{target.suffix}"
    got.write_text(result.stdout)
    # A cost at the rounding floor of the lengths' squares compares absolutely.
    assert math.isclose(arap_cost(args, got), arap_cost(args, target), rel_tol=RTOL,
                        abs_tol=1e-15 * size**2), name


def runs_arap(args: list[str]) -> bool:
    """Whether an ``edit`` command's pipeline ends with ``arap`` (its default does)."""
    if args[0] != "edit" or "--config" in args:
        return False
    if "--stages" in args:
        return "arap" in args[args.index("--stages") + 1].split(",")
    return True


def arap_cost(args: list[str], output: Path) -> float:
    """``laptraj metrics``' eq-21 ARAP cost of ``output`` against the command's input."""
    import json

    command = ["metrics", args[1], str(output), "--format", "json"]
    if "-c" in args:
        command += ["-c", args[args.index("-c") + 1]]
    if "--mu" in args:
        command += ["--mu", args[args.index("--mu") + 1]]
    done = CliRunner().invoke(cli, command, catch_exceptions=False)
    assert done.exit_code == 0, done.stderr
    found = json.loads(done.stdout)
    return float((found[0] if isinstance(found, list) else found)["arap_cost"])


def test_every_case_has_an_expected_output():
    assert CASES, "no golden cases found"
    for name in CASES:
        assert expected_file(GOLDEN / name).exists(), name

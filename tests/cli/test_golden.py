"""Golden-file tests of the command line.

Each folder ``tests/golden/<case>/`` holds the inputs, a file ``command``
with the arguments after ``laptraj`` (the output goes to stdout), and the
expected stdout in ``expected`` (any extension). Numbers are compared with a
tolerance; everything else exactly. ``pytest --update-golden`` rewrites the
expected files from the current code.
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


def expected_file(case: Path) -> Path:
    found = sorted(case.glob("expected*"))
    return found[0] if found else case / "expected.csv"


def tokens(text: str):
    for token in text.replace(",", " ").replace("[", " ").replace("]", " ").split():
        try:
            yield float(token)
        except ValueError:
            yield token


def same(actual: str, expected: str) -> bool:
    a, e = list(tokens(actual)), list(tokens(expected))
    if len(a) != len(e):
        return False
    for x, y in zip(a, e, strict=True):
        if isinstance(x, float) and isinstance(y, float):
            if not math.isclose(x, y, rel_tol=RTOL, abs_tol=ATOL):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("name", CASES)
def test_golden(name, request, monkeypatch):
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
    assert same(result.stdout, target.read_text()), (
        f"output of `laptraj {' '.join(args)}` differs from {target.relative_to(GOLDEN)}"
    )


def test_every_case_has_an_expected_output():
    assert CASES, "no golden cases found"
    for name in CASES:
        assert expected_file(GOLDEN / name).exists(), name

"""Shared pytest configuration: the --update-golden option, a headless plot backend and
derandomized property tests (every run draws the same examples)."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# One BLAS thread per test process (and the CLI processes the tests start): the suite runs
# one process per core, where more BLAS threads only contend (an SVD of 156 x 231 took 6x
# longer with two threads on two busy cores). Set before anything imports numpy.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

try:
    from hypothesis import settings as _hypothesis_settings
except ImportError:  # pragma: no cover - hypothesis is in the test extra
    pass
else:
    _hypothesis_settings.register_profile("laptraj", derandomize=True, database=None)
    _hypothesis_settings.load_profile("laptraj")


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden",
        action="store_true",
        default=False,
        help="Rewrite the expected outputs of tests/golden/<case>/ from the current code.",
    )

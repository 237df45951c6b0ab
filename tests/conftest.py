"""Shared pytest configuration: the --update-golden option and a headless plot backend."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden",
        action="store_true",
        default=False,
        help="Rewrite the expected outputs of tests/golden/<case>/ from the current code.",
    )

"""Running ``laptraj`` from a test: in this process, or as a real subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from click.testing import CliRunner, Result
from laptraj_cli.main import cli


def invoke_in(folder: str | os.PathLike, args, **kwargs: Any) -> Result:
    """``laptraj ARGS`` in this process, from ``folder`` (``CliRunner.invoke`` keywords)."""
    here = os.getcwd()
    os.chdir(folder)
    try:
        return CliRunner().invoke(cli, [str(a) for a in args], **kwargs)
    finally:
        os.chdir(here)


def run_in(folder: Path, args, **kwargs: Any) -> subprocess.CompletedProcess:
    """``python -m laptraj_cli.main ARGS`` from ``folder`` (``subprocess.run`` keywords)."""
    return subprocess.run([sys.executable, "-m", "laptraj_cli.main", *map(str, args)],
                          cwd=folder, capture_output=True, **kwargs)

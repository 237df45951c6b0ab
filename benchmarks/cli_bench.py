"""The ``cli`` section: ``laptraj edit`` as a whole process against the import floor.

Input: the bundled ``samples/jshape.csv`` (a LASA demo, 1000 samples) and
its constraints file. Commands, each a fresh process of this interpreter's
environment, output to a file in a temporary folder:

* ``python -c "import numpy, yaml, click"``: the imports a job on numpy
  alone cannot avoid, the floor of ``--stages align,laplace`` (target:
  at most 1.25x);
* ``laptraj edit ... --stages align,laplace``;
* ``python -c "import numpy, scipy.linalg, yaml, click"``: the floor of
  the default pipeline, which needs scipy for arap (target: at most 1.3x);
* ``laptraj edit ... --stages align,laplace,arap`` (the default pipeline,
  when the arap stage is registered);
* ``python -c pass``: the bare interpreter, for scale.

``laptraj`` is the console script next to ``sys.executable`` when it
exists, else ``python -m laptraj_cli.main``. The commands run interleaved
(round robin) so that a slow period of the shared machine hits all of them.

Bytecode: the processes run with Python's bytecode cache enabled
(``PYTHONDONTWRITEBYTECODE`` removed from their environment), so after the
warm-up round laptraj's modules load from ``__pycache__`` as numpy's and
scipy's do, the state of a regular installation (pip compiles bytecode at
install time). Without it, every process of an editable install would
recompile laptraj's sources while numpy's and scipy's load compiled.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import Column, Section, Timing, check, ratio

NAME = "cli"
TITLE = "cli: wall time of whole processes, 1000-sample file (samples/jshape.csv)"
ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "samples" / "jshape.csv"
CONSTRAINTS = ROOT / "samples" / "jshape.constraints.yaml"
FLOOR = "import numpy, scipy.linalg, yaml, click"

COLUMNS = [
    Column.shared("command"),
    Column.shared("wall time"),
    Column("floor_ratio", "t/t_floor", "ratio"),
    Column("floor", "floor"),
]


def laptraj_command() -> list[str]:
    """The console script beside this interpreter, else ``python -m laptraj_cli.main``."""
    script = Path(sys.executable).with_name("laptraj")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "laptraj_cli.main"]


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _run(argv: list[str], cwd: str, env: dict[str, str]) -> float:
    began = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          check=False)
    elapsed = time.perf_counter() - began
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()}")
    return elapsed


NUMPY_FLOOR = "import numpy, yaml, click"
NUMPY_FLOOR_LABEL = f"floor: python -c '{NUMPY_FLOOR}'"
SCIPY_FLOOR_LABEL = f"floor with scipy: python -c '{FLOOR}'"
#: Command label -> (the floor it is compared with, the target ratio).
TARGETS = {
    "laptraj edit --stages align,laplace": (NUMPY_FLOOR_LABEL, 1.25),
    "laptraj edit --stages align,laplace,arap": (SCIPY_FLOOR_LABEL, 1.3),
}


def commands(workdir: str) -> dict[str, list[str]]:
    """The measured commands, by label."""
    from laptraj.stages import STAGES

    laptraj = laptraj_command()
    edit = [*laptraj, "edit", str(SAMPLE), "-c", str(CONSTRAINTS)]
    out = {
        NUMPY_FLOOR_LABEL: [sys.executable, "-c", NUMPY_FLOOR],
        "laptraj edit --stages align,laplace":
            [*edit, "--stages", "align,laplace", "-o", os.path.join(workdir, "a.csv")],
        SCIPY_FLOOR_LABEL: [sys.executable, "-c", FLOOR],
    }
    if "arap" in STAGES:
        out["laptraj edit --stages align,laplace,arap"] = [
            *edit, "--stages", "align,laplace,arap", "-o", os.path.join(workdir, "b.csv")]
    out["python -c pass"] = [sys.executable, "-c", "pass"]
    return out


def run(*, repeats: int = 20) -> Section:
    """Run the section: ``repeats`` interleaved rounds after one warm-up round."""
    from laptraj.stages import STAGES

    section = Section(NAME, TITLE, columns=COLUMNS)
    with tempfile.TemporaryDirectory(prefix="laptraj-bench-cli-") as workdir:
        argvs = commands(workdir)
        env = _environment()
        for argv in argvs.values():  # warm-up: file cache, compiled bytecode
            _run(argv, workdir, env)
        samples: dict[str, list[float]] = {label: [] for label in argvs}
        for _ in range(repeats):
            for label, argv in argvs.items():
                samples[label].append(_run(argv, workdir, env))
    timings = {label: Timing.of(values) for label, values in samples.items()}
    for label, timing in timings.items():
        floor_label = TARGETS.get(label, (NUMPY_FLOOR_LABEL, None))[0]
        is_floor = label.startswith("floor")
        section.rows.append({
            "command": label,
            "argv": argvs[label],
            "time": timing.as_dict(),
            "floor": None if is_floor else floor_label.split(": ", 1)[1],
            "floor_ratio": None if is_floor else ratio(timing.median,
                                                       timings[floor_label].median),
        })
    for label, (floor_label, target) in TARGETS.items():
        row = next((r for r in section.rows if r["command"] == label), None)
        section.targets.append(check(f"{label.removeprefix('laptraj ')} / "
                                     f"{floor_label.split(': ', 1)[1]}",
                                     row and row["floor_ratio"], target, kind="ratio"))
    if "arap" not in STAGES:
        section.notes.append("align,laplace,arap: not available (no 'arap' stage registered)")
    section.notes.append(f"laptraj = {' '.join(laptraj_command())}; input "
                         f"{SAMPLE.relative_to(ROOT)} with {CONSTRAINTS.relative_to(ROOT)}")
    section.notes.append("processes run with the bytecode cache on (PYTHONDONTWRITEBYTECODE "
                         "unset), as in a regular install")
    return section

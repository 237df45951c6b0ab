"""The ``io`` section: reading and writing trajectories at the solver's speed.

Whole processes on a generated 1e6 x 3 file (seeded random walk, about 60
MB of CSV), interleaved round robin so that the shared machine's load hits
every command alike:

* ``python -c "import numpy; numpy.loadtxt('big.csv', delimiter=',', skiprows=1)"``: the
  CSV floor;
* ``laptraj edit big.csv -c c.yaml --stages align,laplace -o out.csv`` (with pyarrow, when
  installed), and the same with pyarrow hidden from the process: both must
  write the same bytes, the shortest exact form of every number;
* ``python -c "import numpy, scipy.linalg, yaml, click"``: the import floor, and
  ``laptraj edit big.npy ... -o out.npy``, against that floor plus the
  in-process solve (align + laplace on the same array);
* on the 1000-sample sample file: whether the small-file path imports pyarrow.

Peak memory is each process's maximum resident set size (``wait4``). The
batch row runs :func:`benchmarks.batch_bench.measure` with one worker
(1000 files x 1000 samples, ``align,laplace``), the method of the README's
earlier figure (about 220 files/s): the target is twice that.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import Column, Section, Timing, check, check_flag, ratio, size_label

NAME = "io"
TITLE = "io: CSV and NumPy of n x 3 samples, whole processes; batch files/s"
ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "samples" / "jshape.csv"
SAMPLE_CONSTRAINTS = ROOT / "samples" / "jshape.constraints.yaml"
#: The batch figure before this section's work (README, 2026-12-12).
BATCH_BEFORE = 219.0

COLUMNS = [
    Column.shared("command"),
    Column.shared("wall time"),
    Column("ratio", "ratio to its floor", "ratio"),
    Column("peak_mb", "peak MB", "float"),
]

CONSTRAINTS = """constraints:
  - index: 0
    position: [0.0, 0.0, 1.0]
  - index: {middle}
    offset: [0.5, -0.25, 0.1]
  - index: -1
    position: [2.0, 1.0, 0.0]
"""

NO_ARROW = ("import sys; sys.modules['pyarrow'] = None; "
            "from laptraj_cli.main import main; sys.argv[0] = 'laptraj'; main()")
SMALL_PROBE = ("import sys; from laptraj_cli.main import cli\n"
               "try:\n    cli.main(sys.argv[1:], standalone_mode=False)\n"
               "finally:\n    print('pyarrow' in sys.modules, file=sys.stderr)")


def make_files(folder: str, n: int, seed: int = 0) -> dict[str, str]:
    """Write ``big.csv``, ``big.npy`` and ``c.yaml`` (an n x 3 random walk)."""
    from laptraj.io import write_trajectory
    from laptraj.trajectory import Trajectory

    rng = np.random.default_rng(seed)
    points = np.cumsum(rng.normal(scale=1e-3, size=(n, 3)), axis=0)
    points[::97, 1] = 0.0  # some zeros and whole numbers, where number layouts differ
    trajectory = Trajectory(("x", "y", "z"), points)
    paths = {k: os.path.join(folder, v) for k, v in
             (("csv", "big.csv"), ("npy", "big.npy"), ("c", "c.yaml"))}
    with open(paths["csv"], "wb") as stream:
        write_trajectory(stream, trajectory, "csv")
    np.save(paths["npy"], points)
    Path(paths["c"]).write_text(CONSTRAINTS.format(middle=n // 2), encoding="utf-8")
    return paths


#: Runs a command and prints its peak resident size. A small process of its own, because a
#: child forked from the (large) benchmark process starts with the parent's resident size.
PEAK = ("import os, resource, sys, time; t = time.perf_counter(); "
        "pid = os.posix_spawn(sys.argv[1], sys.argv[1:], os.environ); "
        "_, status, usage = os.wait4(pid, 0); "
        "print(f'@@ {time.perf_counter() - t} {usage.ru_maxrss}', file=sys.stderr); "
        "sys.exit(os.waitstatus_to_exitcode(status))")


def _run(argv: list[str], cwd: str) -> tuple[float, float, str]:
    """Wall time, peak resident MB and stderr of one process."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    done = subprocess.run([sys.executable, "-c", PEAK, *argv], cwd=cwd, env=env,
                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, check=False)
    err = done.stderr.decode("utf-8", "replace")
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({done.returncode}): {err.strip()}")
    last = err.strip().splitlines()[-1].split()
    return float(last[1]), int(last[2]) / 1024, err.rsplit("@@", 1)[0]


def _solve_seconds(npy: str, constraints: str, repeats: int) -> float:
    """align + laplace on the big array, in-process (the solve the npy row may add).

    With BLAS threads as ``laptraj edit`` sets them (:func:`laptraj.job.blas_threads_for`).
    """
    from laptraj.constraints import read_constraints, resolve
    from laptraj.io import read_trajectory
    from laptraj.job import blas_threads_for
    from laptraj.pipeline import build_pipeline, run_pipeline

    with open(npy, "rb") as stream:
        trajectory = read_trajectory(stream, npy, "npy")
    with open(constraints, encoding="utf-8") as stream:
        cset = read_constraints(stream, constraints, "yaml")
    resolved = resolve(cset, trajectory)
    pipeline = build_pipeline(stages=["align", "laplace"])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        with blas_threads_for(trajectory):  # as laptraj edit runs it
            run_pipeline(pipeline, trajectory, resolved)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run(*, n: int = 1_000_000, repeats: int = 3, batch_files: int = 1000,
        batch_repeats: int = 2) -> Section:
    """Run the section."""
    from benchmarks.cli_bench import laptraj_command
    from laptraj.io.text import arrow_available

    section = Section(NAME, TITLE, columns=COLUMNS)
    laptraj = laptraj_command()
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="laptraj-bench-io-") as work:
        paths = make_files(work, n)
        edit = ["edit", paths["csv"], "-c", paths["c"], "--stages", "align,laplace"]
        argvs = {
            "loadtxt": [py, "-c", "import numpy; numpy.loadtxt('big.csv', delimiter=',', "
                                  "skiprows=1)"],
            "edit csv": [*laptraj, *edit, "-o", "out.csv"],
            "edit csv, no pyarrow": [py, "-c", NO_ARROW, *edit, "-o", "out_plain.csv"],
            "import floor": [py, "-c", "import numpy, scipy.linalg, yaml, click"],
            "edit npy": [*laptraj, "edit", paths["npy"], "-c", paths["c"], "--stages",
                         "align,laplace", "-o", "out.npy"],
        }
        for argv in argvs.values():  # warm-up: page cache, bytecode
            _run(argv, work)
        samples: dict[str, list[tuple[float, float]]] = {k: [] for k in argvs}
        for _ in range(repeats):
            for label, argv in argvs.items():
                elapsed, peak, _ = _run(argv, work)
                samples[label].append((elapsed, peak))
        same = Path(work, "out.csv").read_bytes() == Path(work, "out_plain.csv").read_bytes()
        solve = _solve_seconds(paths["npy"], paths["c"], repeats)
        _, _, probe = _run([py, "-c", SMALL_PROBE, "edit", str(SAMPLE), "-c",
                            str(SAMPLE_CONSTRAINTS), "--stages", "align,laplace", "-o",
                            os.path.join(work, "small.csv")], work)
        small_arrow = probe.strip().splitlines()[-1] == "True"
    timings = {k: Timing.of([e for e, _ in v]) for k, v in samples.items()}
    peaks = {k: max(p for _, p in v) for k, v in samples.items()}
    floors = {"edit csv": timings["loadtxt"].median,
              "edit csv, no pyarrow": timings["loadtxt"].median,
              "edit npy": timings["import floor"].median + solve}
    for label, argv in argvs.items():
        section.rows.append({"command": label, "argv": argv, "time": timings[label].as_dict(),
                             "ratio": ratio(timings[label].median, floors.get(label))
                             if label in floors else None,
                             "peak_mb": peaks[label]})
    csv_row = section.rows[1]
    section.targets += [
        check(f"edit {size_label(n)} CSV / numpy.loadtxt", csv_row["ratio"], 2.5, kind="ratio",
              note="" if arrow_available() else "pyarrow not installed"),
        check(f"edit {size_label(n)} CSV peak memory", csv_row["peak_mb"], 300.0, unit="MB"),
        check_flag("same output bytes with and without pyarrow", same),
        check(f"edit {size_label(n)} .npy / (import floor + solve)", section.rows[4]["ratio"], 1.2,
              kind="ratio", note=f"solve {solve * 1e3:.0f} ms in-process"),
        check_flag("small file (1000 samples) does not import pyarrow", not small_arrow),
    ]
    try:
        from benchmarks import batch_bench

        result = batch_bench.measure(files=batch_files, samples=1000, workers=(1,),
                                     repeats=batch_repeats, config={"stages": ["align",
                                                                               "laplace"]})
        rate = result["runs"]["1"]["median_files_per_second"]
        runs = result["runs"]["1"]["runs"]
        split = "/".join(f"{statistics.median(r[k] for r in runs) * 1e3:.2f}"
                         for k in ("read", "compute", "write", "scheduling"))
        section.rows.append({"command": f"batch, 1 worker, {batch_files} files x 1000 samples "
                                        f"({rate:.0f} files/s; ms read/compute/write/rest "
                                        f"{split})",
                             "time": Timing.of([r["wall"] for r in runs]).as_dict(),
                             "ratio": rate / BATCH_BEFORE, "peak_mb": None})
        section.targets.append(check("batch 1 worker files/s vs 219 before", rate / BATCH_BEFORE,
                                     2.0, op=">=", kind="ratio"))
    except ImportError as exc:  # pragma: no cover - the batch pieces are missing
        section.notes.append(f"batch row not measured: {exc}")
    section.notes += [
        f"n = {n} x 3 (random walk, every 97th y zero); pyarrow "
        f"{'installed' if arrow_available() else 'not installed'}; 'no pyarrow' hides it "
        "from the process (sys.modules['pyarrow'] = None)",
        "ratios: edit csv against numpy.loadtxt of the same file; edit npy against the import "
        "floor plus the in-process align+laplace solve",
    ]
    return section

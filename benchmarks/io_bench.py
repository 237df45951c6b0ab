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
batch rows run ``laptraj.batch.run_batch`` with one worker on the folder of
:func:`benchmarks.batch_bench.make_folder` (1000 files x 1000 samples,
``align,laplace``), the method of the README's earlier figure (219 files/s
on 2026-12-12): a warm-up run, then timed runs. The code now and the code
before this section's work (:data:`BEFORE_COMMIT`, extracted with ``git
archive`` from this repository's history) each run in a process of their own
(:mod:`benchmarks.batch_driver`), their timed runs alternating; the target
is twice the files/s of the code before. Without the history (no git, a
shallow clone), or when the code before cannot run with today's libraries,
the row compares against the recorded 219 and says why.
"""

from __future__ import annotations

import contextlib
import json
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
#: The batch figure before this section's work (README, 2026-12-12, an earlier and faster
#: machine): compared against only when the code before cannot be run here.
BATCH_BEFORE = 219.0
#: The code before this section's work: the parent of the first commit of the format registry
#: (7a84612, "Format registry: one module per trajectory format, binary streams, ...").
BEFORE_COMMIT = "1ff86d5cbb49facac2376370fc6a80ec9c460097"
DRIVER = Path(__file__).resolve().parent / "batch_driver.py"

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


def _checkout_before(folder: str) -> tuple[str | None, str]:
    """``laptraj/`` of :data:`BEFORE_COMMIT` extracted into ``folder``; or None and why not.

    From the history of the repository this benchmark runs in (``git archive``).
    """
    import io
    import tarfile

    try:
        done = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar",
                               BEFORE_COMMIT, "laptraj"], capture_output=True, check=False)
    except OSError as exc:
        return None, f"git cannot run ({exc.strerror or exc})"
    if done.returncode != 0:
        reason = done.stderr.decode("utf-8", "replace").strip().splitlines() or ["no output"]
        return None, f"repository history unavailable ({reason[0]})"
    with tarfile.open(fileobj=io.BytesIO(done.stdout)) as archive:
        if hasattr(tarfile, "data_filter"):
            archive.extractall(folder, filter="data")
        else:  # pragma: no cover - Python before 3.11.4; the archive is this repository's
            archive.extractall(folder)
    return folder, ""


class _Driver:
    """One :mod:`benchmarks.batch_driver` process, laptraj imported from ``root``."""

    def __init__(self, root: str, args: list[str]):
        env = dict(os.environ, PYTHONPATH=root)
        self.process = subprocess.Popen([sys.executable, "-P", str(DRIVER), *args], env=env,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True)
        self.warm = self._result()
        where = os.path.realpath(self.warm["laptraj"])
        if not where.startswith(os.path.realpath(root) + os.sep):
            self.close()
            raise RuntimeError(f"batch driver imported laptraj from {where}, not from {root}")

    def _result(self) -> dict:
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        if not line:
            self.close()
            raise RuntimeError(f"its batch driver ended with status {self.process.returncode}; "
                               "its error output is above")
        return json.loads(line)

    def run(self) -> dict:
        """One timed batch run."""
        assert self.process.stdin is not None
        try:
            self.process.stdin.write("run\n")
            self.process.stdin.flush()
        except BrokenPipeError:
            self.close()
            raise RuntimeError(f"its batch driver ended with status {self.process.returncode}; "
                               "its error output is above") from None
        return self._result()

    def close(self) -> None:
        if self.process.stdin is not None:
            with contextlib.suppress(BrokenPipeError):
                self.process.stdin.close()
        self.process.wait()


def _interleaved(roots: dict[str, str], args: list[str], out: str,
                 repeats: int) -> dict[str, list[dict]]:
    """Timed batch runs of each checkout in ``roots``, one after the other, ``repeats`` rounds."""
    drivers: dict[str, _Driver] = {}
    try:
        for key, root in roots.items():  # warm-ups one at a time
            drivers[key] = _Driver(root, [*args[:2], os.path.join(out, f"out-{key}"), args[2]])
        runs: dict[str, list[dict]] = {key: [] for key in roots}
        for _ in range(repeats):
            for key, driver in drivers.items():
                runs[key].append(driver.run())
    finally:
        for driver in drivers.values():
            driver.close()
    return runs


def _batch_figures(runs: list[dict]) -> dict:
    """Median files/s, CPU ms per file and the per-file split of some driver runs."""
    per_file = [{k: r[k] / r["files"] for k in ("wall", "cpu", "read", "compute", "write")}
                for r in runs]
    for r in per_file:
        r["rest"] = max(0.0, r["wall"] - r["read"] - r["compute"] - r["write"])
    return {"rate": statistics.median(r["files"] / r["wall"] for r in runs),
            "cpu_ms": statistics.median(r["cpu"] for r in per_file) * 1e3,
            "split": "/".join(f"{statistics.median(r[k] for r in per_file) * 1e3:.2f}"
                              for k in ("read", "compute", "write", "rest")),
            "time": Timing.of([r["wall"] for r in runs]).as_dict()}


def _batch_rows(section: Section, files: int, repeats: int) -> None:
    """The batch rows: 1 worker, the code now and the code before, in the same run."""
    try:
        from benchmarks.batch_bench import CONFIG, make_folder
    except ImportError as exc:  # pragma: no cover - the batch pieces are missing
        section.notes.append(f"batch row not measured: {exc}")
        return
    with tempfile.TemporaryDirectory(prefix="laptraj-bench-batch-") as work:
        source, constraints = make_folder(work, files, 1000)
        before, why = _checkout_before(os.path.join(work, "before"))
        args = [source, constraints, json.dumps(CONFIG)]
        runs = None
        if before is not None:
            try:  # the code before first: if it cannot run here, that shows at once
                runs = _interleaved({"before": before, "now": str(ROOT)}, args, work, repeats)
            except RuntimeError as exc:
                why = f"the code before did not run here ({exc})"
        if runs is None:
            runs = _interleaved({"now": str(ROOT)}, args, work, repeats)
    now = _batch_figures(runs["now"])
    old = _batch_figures(runs["before"]) if "before" in runs else None
    label = f"batch, 1 worker, {files} files x 1000 samples"
    section.rows.append({
        "command": f"{label} ({now['rate']:.0f} files/s, CPU {now['cpu_ms']:.2f} ms per file; "
                   f"ms read/compute/write/rest {now['split']})",
        "time": now["time"], "ratio": now["rate"] / (old["rate"] if old else BATCH_BEFORE),
        "peak_mb": None})
    if old is None:
        note = (f"{why}: against the recorded {BATCH_BEFORE:.0f} files/s (2026-12-12, "
                "another machine)")
    else:
        section.rows.append({
            "command": f"{label}, the code before ({BEFORE_COMMIT[:7]}; {old['rate']:.0f} "
                       f"files/s, CPU {old['cpu_ms']:.2f} ms per file; ms read/compute/write/"
                       f"rest {old['split']})", "time": old["time"], "ratio": None,
            "peak_mb": None})
        note = (f"the code before ({BEFORE_COMMIT[:7]}) in the same run, alternating: "
                f"{old['rate']:.0f} files/s; CPU per file {old['cpu_ms']:.2f} -> "
                f"{now['cpu_ms']:.2f} ms ({old['cpu_ms'] / now['cpu_ms']:.2f}x less)")
    section.targets.append(check("batch 1 worker files/s vs the code before",
                                 now["rate"] / (old["rate"] if old else BATCH_BEFORE), 2.0,
                                 op=">=", kind="ratio", note=note))


def run(*, n: int = 1_000_000, repeats: int = 7, batch_files: int = 1000,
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
    _batch_rows(section, batch_files, batch_repeats)
    section.notes += [
        f"n = {n} x 3 (random walk, every 97th y zero); pyarrow "
        f"{'installed' if arrow_available() else 'not installed'}; 'no pyarrow' hides it "
        "from the process (sys.modules['pyarrow'] = None)",
        "ratios: edit csv against numpy.loadtxt of the same file; edit npy against the import "
        "floor plus the in-process align+laplace solve",
    ]
    return section

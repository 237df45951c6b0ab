"""Throughput of ``laptraj batch``: files per second with 1 and more local workers.

Run ``python -m benchmarks.batch_bench`` from the repository root (``--help``
for the options). It writes a folder of trajectories (the bundled JShape
sample, each file rotated, scaled and bent by a seeded random amount, 2-D
or 3-D) and one shared constraints file (an absolute start, offsets at
sample 600 and at the end), then runs :func:`laptraj.batch.run_batch` on
it several times per worker count, interleaved so that a change in the
machine's load hits every configuration alike. No Dask cluster is needed.

:func:`measure` returns plain data (see its docstring) so a benchmark
section can import it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from laptraj.batch import DONE, plan, run_batch
from laptraj.io import read_trajectory, write_trajectory
from laptraj.pipeline import build_pipeline
from laptraj.trajectory import Trajectory

SAMPLE = Path(__file__).resolve().parent.parent / "samples" / "jshape.csv"
SHARED_CONSTRAINTS = """\
constraints:
  - index: 0
    position: {start}
  - index: 600
    offset: {middle}
  - index: -1
    offset: {end}
"""


def make_folder(folder: str | os.PathLike, files: int = 1000, samples: int = 1000,
                dim: int = 2, seed: int = 0) -> tuple[str, str]:
    """Write ``files`` trajectory CSVs and a shared constraints file.

    Parameters
    ----------
    folder : path
        Created if needed; the trajectories go to ``folder/demos``.
    files, samples : int
        Number of files and samples per file (resampled from the JShape demo).
    dim : {2, 3}
        Coordinates per sample (3-D adds a smooth ``z``).
    seed : int

    Returns
    -------
    (input_dir, constraints_path) : (str, str)
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    with open(SAMPLE, encoding="utf-8") as stream:
        base = read_trajectory(stream, str(SAMPLE), "csv")
    assert base.times is not None  # the sample has a time column
    s = np.linspace(0.0, 1.0, samples)
    src = np.linspace(0.0, 1.0, base.n)
    points = np.column_stack([np.interp(s, src, base.points[:, j]) for j in range(2)])
    times = np.interp(s, src, base.times)
    if dim == 3:
        points = np.column_stack([points, 5.0 * np.sin(np.pi * s)])
    columns = ("t", "x", "y", "z")[: dim + 1]
    demos = Path(folder) / "demos"
    demos.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for k in range(files):
        angle = rng.uniform(-0.3, 0.3)
        rotation = np.eye(dim)
        rotation[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
        bend = rng.normal(0.0, 1.0, dim) * np.sin(np.pi * s)[:, None]
        moved = rng.uniform(0.8, 1.2) * points @ rotation.T + bend + rng.normal(0, 2.0, dim)
        with open(demos / f"demo{k:05d}.csv", "w", encoding="utf-8", newline="") as stream:
            write_trajectory(stream, Trajectory(columns, moved, times), "csv")
    path = Path(folder) / "shared.constraints.yaml"
    path.write_text(SHARED_CONSTRAINTS.format(
        start=[24.0, 24.0, 0.0][:dim], middle=[0.0, -4.0, 1.0][:dim],
        end=[0.0, 5.0, 0.0][:dim]), encoding="utf-8")
    return str(demos), str(path)


#: The pipeline the targets are stated for (the default pipeline may hold more).
CONFIG: dict[str, Any] = {"stages": ["align", "laplace"]}


def _run(input_dir: str, constraints: str, output: str, workers: int,
         config: Mapping[str, Any]) -> dict[str, Any]:
    shutil.rmtree(output, ignore_errors=True)
    start = time.perf_counter()
    report = run_batch(input_dir, output, config, shared_constraints=constraints,
                       workers=workers)
    wall = time.perf_counter() - start
    done = [r for r in report.results if r.status == DONE]
    if len(done) != len(report.results):
        failed = next(r for r in report.results if r.status != DONE)
        raise RuntimeError(f"benchmark run did not process every file: {failed}")
    n = len(done)
    busy = sum(r.seconds for r in done)
    return {
        "workers": report.workers,
        "wall": wall,
        "files_per_second": n / wall,
        "read": sum(r.read_seconds for r in done) / n,
        "compute": sum(r.compute_seconds for r in done) / n,
        "write": sum(r.write_seconds for r in done) / n,
        # Worker time not spent inside the files: start-up, sending work and
        # results, idle time at the end, and the planning in the main process.
        "scheduling": max(0.0, wall * report.workers - busy) / n,
    }


def _spin(n: int) -> int:
    total = 0
    for i in range(n):
        total += i
    return total


def parallel_ceiling(workers: int, tasks: int = 8, size: int = 2_000_000) -> float:
    """Speedup of ``workers`` processes over one on a pure-Python CPU task, now.

    The machine's own limit at the moment of measuring (other programs
    using the CPUs lower it): the batch speedup cannot exceed it by much.
    """
    start = time.perf_counter()
    for _ in range(tasks):
        _spin(size)
    serial = time.perf_counter() - start
    if workers == 1:
        return 1.0
    import concurrent.futures as cf

    with cf.ProcessPoolExecutor(workers) as pool:
        list(pool.map(_spin, [1] * workers))
        start = time.perf_counter()
        list(pool.map(_spin, [size] * tasks))
        parallel = time.perf_counter() - start
    return serial / parallel


def measure(files: int = 1000, samples: int = 1000, dim: int = 2,
            workers: Sequence[int] = (1, 2), repeats: int = 3,
            folder: str | None = None,
            config: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Measure batch throughput for each worker count.

    Parameters
    ----------
    files, samples, dim : int
        The generated data set (see :func:`make_folder`).
    workers : sequence of int
        Worker counts to compare; 1 runs in-process, more use a process pool.
    repeats : int
        Runs per worker count (interleaved).
    folder : str, optional
        Where to put the data (default: a temporary folder, removed after).
    config : dict, optional
        Pipeline config (default: :data:`CONFIG`, ``align,laplace``).

    Returns
    -------
    dict
        ``files``, ``samples``, ``dim``, ``stages``, ``cpu_count``, ``plan_seconds`` (discovery
        and pairing of all files), and ``runs``: per worker count (as a string
        key) the list of runs, each with ``wall``, ``files_per_second`` and the
        mean per-file ``read``, ``compute``, ``write`` and ``scheduling``
        seconds, plus ``median_files_per_second`` and ``best_files_per_second``;
        ``machine_speedup`` (median of :func:`parallel_ceiling`, measured
        right after each run); ``speedup`` maps each worker count to its
        median throughput over the first count's.
    """
    config = dict(CONFIG if config is None else config)
    owned = folder is None
    root = tempfile.mkdtemp(prefix="laptraj-batch-bench-") if folder is None else folder
    try:
        input_dir, constraints = make_folder(root, files, samples, dim)
        output = os.path.join(root, "out")
        start = time.perf_counter()
        plan(input_dir, output, shared_constraints=constraints)
        plan_seconds = time.perf_counter() - start
        _run(input_dir, constraints, output, 1, config)  # warm-up: imports, caches, page cache
        runs: dict[str, list[dict[str, Any]]] = {str(w): [] for w in workers}
        ceilings: dict[str, list[float]] = {str(w): [] for w in workers}
        for _ in range(repeats):
            for w in workers:
                runs[str(w)].append(_run(input_dir, constraints, output, w, config))
                ceilings[str(w)].append(parallel_ceiling(w))
    finally:
        if owned:
            shutil.rmtree(root, ignore_errors=True)
    out: dict[str, Any] = {"files": files, "samples": samples, "dim": dim,
                           "stages": list(build_pipeline(config).names),
                           "cpu_count": os.cpu_count(), "plan_seconds": plan_seconds,
                           "runs": {}, "speedup": {}}
    for key, items in runs.items():
        rates = [r["files_per_second"] for r in items]
        out["runs"][key] = {"runs": items, "median_files_per_second": statistics.median(rates),
                            "best_files_per_second": max(rates),
                            "machine_speedup": statistics.median(ceilings[key])}
    first = out["runs"][str(workers[0])]["median_files_per_second"]
    out["speedup"] = {w: r["median_files_per_second"] / first for w, r in out["runs"].items()}
    return out


def _print(result: dict[str, Any]) -> None:
    print(f"{result['files']} files x {result['samples']} samples, {result['dim']}-D, "
          f"{','.join(result['stages'])}, {result['cpu_count']} CPUs; "
          f"planning {result['plan_seconds']:.3f} s")
    print(f"{'workers':>7} {'files/s (median, best)':>24} {'speedup':>8} {'machine':>8}   "
          "per file (ms): read compute write scheduling")
    for w, r in result["runs"].items():
        runs = r["runs"]
        split = [statistics.median(x[k] for x in runs) * 1e3
                 for k in ("read", "compute", "write", "scheduling")]
        print(f"{w:>7} {r['median_files_per_second']:>14.0f} {r['best_files_per_second']:>9.0f} "
              f"{result['speedup'][w]:>8.2f}x {r['machine_speedup']:>7.2f}x   "
              + " ".join(f"{v:.2f}" for v in split))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--dim", type=int, default=2, choices=(2, 3))
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--stages", default="align,laplace", help="pipeline stages")
    parser.add_argument("--json", action="store_true", help="print the raw result as JSON")
    args = parser.parse_args(argv)
    workers = [int(w) for w in args.workers.split(",")]
    config = {"stages": [s for s in args.stages.split(",") if s]}
    result = measure(args.files, args.samples, args.dim, workers, args.repeats, config=config)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        print()
    else:
        _print(result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

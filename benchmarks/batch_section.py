"""The ``batch`` section: files per second of batch processing, 1 and 2 workers.

The measurement is :func:`benchmarks.batch_bench.measure` (generated
folder of JShape-derived trajectories and one shared constraints file,
``laptraj.batch.run_batch`` through ``align,laplace``, worker counts
interleaved); this module turns its result into the section's table and
targets. The "machine speedup" column is the speedup the machine itself
gave a pure-Python CPU task with the same number of processes right after
each run: other programs on a shared machine lower it, and the batch
speedup cannot exceed it by much.
"""

from __future__ import annotations

import contextlib
import inspect
import statistics

from benchmarks.common import Column, Section, check

NAME = "batch"
#: The pipeline the batch targets are stated for.
CONFIG = {"stages": ["align", "laplace"]}
TITLE = "batch: files per second, align,laplace, 1000-sample files"

COLUMNS = [
    Column("workers", "workers", "int"),
    Column("files", "files", "int"),
    Column("files_per_second", "files/s median", "float"),
    Column("files_per_second_range", "files/s [min, max] xreps"),
    Column("speedup", "speedup vs 1", "ratio"),
    Column("machine_speedup", "machine speedup", "ratio"),
    Column("per_file_ms", "per file ms: read/compute/write/sched."),
]


@contextlib.contextmanager
def _pipeline(batch_bench):
    """Make ``measure`` run :data:`CONFIG` (the default pipeline may hold more stages).

    Passes ``config=`` when ``measure`` takes it; otherwise supplies the
    config to the ``run_batch`` calls it makes while measuring.
    """
    if "config" in inspect.signature(batch_bench.measure).parameters:
        yield {"config": CONFIG}
        return
    original = batch_bench.run_batch

    def run_batch(input_dir, output_dir, config=None, **kwargs):
        return original(input_dir, output_dir, CONFIG if config is None else config, **kwargs)

    batch_bench.run_batch = run_batch
    try:
        yield {}
    finally:
        batch_bench.run_batch = original


def run(*, files: int = 1000, samples: int = 1000, repeats: int = 3,
        workers: tuple[int, ...] = (1, 2)) -> Section:
    """Run the section."""
    from benchmarks import batch_bench  # ImportError: not available

    section = Section(NAME, TITLE, columns=COLUMNS)
    with _pipeline(batch_bench) as extra:
        result = batch_bench.measure(files=files, samples=samples, workers=workers,
                                     repeats=repeats, **extra)
    for w, entry in result["runs"].items():
        runs = entry["runs"]
        rates = [r["files_per_second"] for r in runs]
        split = [statistics.median(r[k] for r in runs) * 1e3
                 for k in ("read", "compute", "write", "scheduling")]
        section.rows.append({
            "workers": int(w),
            "files": result["files"],
            "files_per_second": entry["median_files_per_second"],
            "files_per_second_range": f"[{min(rates):.0f}, {max(rates):.0f}] x{len(rates)}",
            "speedup": result["speedup"][w],
            "machine_speedup": entry["machine_speedup"],
            "per_file_ms": "/".join(f"{v:.2f}" for v in split),
            "runs": runs,
        })
    section.summary = {k: v for k, v in result.items() if k != "runs"}
    two = next((r for r in section.rows if r["workers"] == 2), None)
    section.targets += [
        check("2 workers / 1 worker throughput", two and two["speedup"], 1.7, op=">=",
              kind="ratio", note=two and f"machine speedup now {two['machine_speedup']:.2f}x"),
        check("2 workers files per second", two and two["files_per_second"], 200.0, op=">=",
              kind="float"),
    ]
    section.notes += [
        f"{result['files']} files x {result['samples']} samples, {result['dim']}-D, "
        f"{result['cpu_count']} CPUs, stages {','.join(CONFIG['stages'])}; planning "
        "(discovery + pairing) "
        f"{result['plan_seconds']:.3f} s; measured in-process with laptraj.batch.run_batch "
        "(benchmarks/batch_bench.py).",
        "per file: mean milliseconds reading, computing, writing, and the rest of the workers' "
        "time (start-up, transfer, idle) per file.",
    ]
    return section

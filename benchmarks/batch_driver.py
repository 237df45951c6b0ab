"""Times ``laptraj.batch.run_batch`` in a process of its own, for one checkout of laptraj.

``python benchmarks/batch_driver.py INPUT CONSTRAINTS OUTPUT CONFIG_JSON`` imports
``laptraj`` from wherever ``PYTHONPATH`` points (this file imports nothing
else of the repository, so the code of another commit can be timed with it
the same way), runs the batch once as a warm-up (imports, caches, page
cache), prints one JSON line and then, for each ``run`` line read from
standard input, runs the batch again (one worker, in this process, the
output folder removed first) and prints one JSON line: ``wall`` and
``cpu`` seconds, ``files`` and the summed per-file ``read``, ``compute``
and ``write`` seconds. The io benchmark starts one driver per checkout and
alternates between them, so that the machine's load hits both alike.
"""

from __future__ import annotations

import json
import shutil
import sys
import time


def _once(run_batch, done: str, args: list[str]) -> dict:
    source, constraints, output, config = args
    shutil.rmtree(output, ignore_errors=True)
    cpu, wall = time.process_time(), time.perf_counter()
    report = run_batch(source, output, json.loads(config), shared_constraints=constraints,
                       workers=1)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    results = report.results
    failed = [r for r in results if r.status != done]
    if failed:
        raise SystemExit(f"batch did not process every file: {failed[0]}")
    return {"wall": wall, "cpu": cpu, "files": len(results),
            **{k: sum(getattr(r, f"{k}_seconds") for r in results)
               for k in ("read", "compute", "write")}}


def main(args: list[str]) -> int:
    import laptraj
    from laptraj.batch import DONE, run_batch

    warm = _once(run_batch, DONE, args)
    print(json.dumps({"laptraj": laptraj.__file__, **warm}), flush=True)
    for line in sys.stdin:
        if line.strip() != "run":
            break
        print(json.dumps(_once(run_batch, DONE, args)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""Benchmarks of laptraj: speed, scaling and accuracy against peers, in one run.

Run ``python -m benchmarks`` from the repository root (``--quick`` for a
short run, ``--only laplace,arap`` for some sections, ``--help`` for the
rest). It prints a table grouped by section, with the targets of the issues
and PASS/FAIL, and writes every row to ``benchmarks/results.json``.

Sections: ``laplace`` (:mod:`benchmarks.laplace_bench`), ``arap``
(:mod:`benchmarks.arap_bench`), ``retime`` (:mod:`benchmarks.retime_bench`),
``cli`` (:mod:`benchmarks.cli_bench`) and ``batch``
(:mod:`benchmarks.batch_section`). This folder is not part of the installed
package; it needs the test extras (LASA data) and runs from a checkout.
"""

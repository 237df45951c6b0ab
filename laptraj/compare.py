"""Side-by-side runs of the editing methods on one input (``laptraj compare``).

:data:`METHODS` names every compared method: the stage it runs, what it
starts from (the aligned reference, or the laplace result) and its fixed
parameters. :func:`run_methods` aligns once, runs laplace once, then every
method from its start, timing each. The command (:mod:`laptraj_cli.compare`)
measures the results (:func:`laptraj.metrics.compute_metrics`) and writes
the report.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj.pipeline import build_pipeline, first_where, run_pipeline, stage_supports
from laptraj.stages import STAGES, EditState, Stage


@dataclasses.dataclass(frozen=True)
class Method:
    """A compared method: a stage, what it starts from, and fixed parameters."""

    stage: str
    start: str  # "aligned" or "laplace"
    params: Mapping[str, Any]
    description: str


METHODS: dict[str, Method] = {
    "laplace": Method("laplace", "aligned", {}, "Laplacian editing (eqs 13-15)"),
    "arap": Method("arap", "laplace", {"method": "relaxed"},
                   "relaxed ARAP (eq 21, solved exactly) after laplace"),
    "arap-fast": Method("arap", "laplace", {"method": "relaxed-fast"},
                        "relaxed fast ARAP (the paper's approximation) after laplace"),
    "svd-arap": Method("arap", "laplace", {"method": "svd"},
                       "SVD-based ARAP (local/global) after laplace"),
    "smooth": Method("smooth", "laplace", {},
                     "Laplacian smoothing (eq 24) after laplace"),
    "shear": Method("shear", "aligned", {},
                    "piecewise shearing of the aligned reference"),
}

@dataclasses.dataclass(frozen=True)
class Run:
    """One method's result and run times (seconds)."""

    name: str
    points: np.ndarray
    stage_time: float
    total_time: float


def stage_params(stage: Stage, config: Mapping[str, Any] | None,
                 overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The stage's parameters: defaults, the pipeline file's section, then ``overrides``."""
    pipeline = build_pipeline(config, stages=[stage.name],
                              overrides={stage.name: dict(overrides)})
    return dict(pipeline.steps[0][1])


def unsupported(names, resolved, config) -> dict[str, list[str]]:
    """The kinds of constraint present that each method of ``names`` would ignore.

    Only methods that miss some kind are listed, each with the kinds it
    misses (sorted); a method's stage says what it supports with that
    method's parameters (``relaxed-fast`` and ``svd`` ARAP keep exact
    targets only), as the pipeline's check does for ``edit``.
    """
    missing = {}
    for name in names:
        method = METHODS[name]
        stage = STAGES[method.stage]
        supports, _ = stage_supports(stage, stage_params(stage, config, method.params))
        kinds = sorted(resolved.kinds - supports)
        if kinds:
            missing[name] = kinds
    return missing


def unsupported_message(names, resolved, config, source: str) -> str | None:
    """One line naming the methods that would ignore constraints present, with the fix.

    It starts with the first such constraint's ``file:line: entry:``, else ``source``.
    """
    missing = unsupported(names, resolved, config)
    if not missing:
        return None
    refused = list(missing)
    kinds = sorted({k for ks in missing.values() for k in ks})
    kept = ([n for n in names if n not in missing]
            or [n for n in METHODS if n not in unsupported(METHODS, resolved, config)])
    one = len(refused) == 1
    where = first_where(resolved, kinds[0]) or f"{source}: "
    return (f"{where}{', '.join(refused)} "
            f"{'does' if one else 'do'} not support {' and '.join(kinds)} constraints; "
            f"leave {'it' if one else 'them'} out: --methods {','.join(kept)}")


def _timed(stage: Stage, state: EditState, params: Mapping[str, Any]) -> tuple[EditState, float]:
    begin = time.perf_counter()
    out = stage.run(state, params)
    return out, time.perf_counter() - begin


def run_methods(trajectory, resolved, config, names, mu: float | None):
    """Align once, run laplace once, then every method from its start.

    Returns
    -------
    aligned : EditState
        The state after ``align`` (``.reference`` is the aligned reference).
    runs : list of Run
    mu : float
        The mu used (``--mu``, else the pipeline file's ``arap.mu``, else 0.1).
    """
    stages = {METHODS[n].stage for n in names} | {"laplace", "arap"}
    found = {s: STAGES[s] for s in sorted(stages)}
    if mu is None:
        mu = stage_params(found["arap"], config, {})["mu"]
    params = {}
    for name in names:
        method = METHODS[name]
        overrides = dict(method.params)
        if method.stage == "arap":
            overrides["mu"] = mu
        params[name] = stage_params(found[method.stage], config, overrides)
    begin = time.perf_counter()
    aligned = run_pipeline(build_pipeline(config, stages=["align"]), trajectory, resolved,
                         check=False)
    align_time = time.perf_counter() - begin
    laplace_params = stage_params(found["laplace"], config, {})
    laplaced, laplace_time = _timed(found["laplace"], aligned, laplace_params)
    starts = {"aligned": (aligned, align_time), "laplace": (laplaced, align_time + laplace_time)}
    runs = []
    for name in names:
        method = METHODS[name]
        if name == "laplace":
            runs.append(Run(name, laplaced.points, laplace_time, align_time + laplace_time))
            continue
        start, before = starts[method.start]
        state, seconds = _timed(found[method.stage], start, params[name])
        runs.append(Run(name, state.points, seconds, before + seconds))
    return aligned, runs, float(mu)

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

from laptraj.pipeline import build_pipeline, run_pipeline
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

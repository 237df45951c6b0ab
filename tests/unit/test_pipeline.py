"""Tests of pipeline configuration."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import InputError, build_pipeline, edit
from laptraj.pipeline import read_config


def config(text):
    return read_config(io.StringIO(text), "pipeline.yaml")


def test_config_values_and_command_line_overrides():
    cfg = config("stages: [align, laplace]\nlaplace: {hard: false, omega: 100, weights: scale}\n")
    pipe = build_pipeline(cfg, overrides={"laplace": {"omega": 5.0}})
    params = dict(pipe.steps[1][1])
    assert pipe.names == ("align", "laplace")
    assert params == {"hard": False, "omega": 5.0, "weights": "scale", "ends": "keep"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("stages: [align, warp]\n", "unknown stage 'warp'"),
        ("stages: [laplace]\nlaplce: {}\n", "unknown key 'laplce'"),
        ("laplace: {omgea: 1}\n", r"unknown parameter laplace.omgea \(valid: hard, omega"),
        ("laplace: {omega: fast}\n", "expected a number, got 'fast'"),
        ("laplace: {omega: -1.0}\n", "must be greater than 0"),
        ("laplace: {hard: yes please}\n", "expected true or false"),
        ("laplace: {weights: cotangent}\n", "expected one of uniform, scale"),
        ("stages: []\n", "no stages"),
        ("stages: [laplace, laplace]\n", "more than once"),
        ("- align\n", "expected a mapping"),
    ],
)
def test_config_errors(text, message):
    with pytest.raises(InputError, match=message):
        build_pipeline(config(text))


@pytest.mark.parametrize(("text", "message"), [
    ("# a pipeline\nstages: [align, warp]\n", "pipeline.yaml:2: unknown stage 'warp'"),
    ("stages:\n  - align\n  - align\n", "pipeline.yaml:2: stage 'align' is listed more"),
    ("laplace: {}\nstages: [retime, laplace]\n", "pipeline.yaml:2: 'retime' must be the last"),
    ("stages: []\n", "pipeline.yaml:1: the pipeline has no stages"),
])
def test_stage_list_errors_name_the_lists_line(text, message):
    with pytest.raises(InputError) as caught:
        build_pipeline(config(text))
    assert str(caught.value).startswith(message)


def test_options_for_a_stage_that_does_not_run_are_an_error():
    with pytest.raises(InputError, match="does not run it"):
        build_pipeline(stages=["align"], overrides={"laplace": {"omega": 2.0}})


def test_similarity_copy_through_the_whole_pipeline():
    rng = np.random.default_rng(0)
    points = np.cumsum(rng.normal(size=(200, 3)), axis=0)
    theta = 0.4
    R = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0],
                  [0, 0, 1]])
    moved = 2.0 * points @ R.T + [1.0, 2.0, 3.0]
    idx = np.arange(200)
    state = edit(points, idx, moved)
    np.testing.assert_allclose(state.points, moved, atol=1e-10)
    # Three samples suffice: align recovers the transform, laplace has nothing left to do.
    state = edit(points, [0, 100, -1], moved[[0, 100, -1]])
    np.testing.assert_allclose(state.points, moved, atol=1e-9)


def test_edit_state_arrays_are_read_only_copies_of_the_caller_s():
    from laptraj.stages.base import EditState

    points = np.arange(12.0).reshape(6, 2)
    state = EditState.start(points, [0, 5], [[1.0, 1.0], [2.0, 2.0]])
    for name in ("points", "reference", "original", "indices", "targets", "weights",
                 "align_mask"):
        assert not getattr(state, name).flags.writeable, name
    points[0] = 99.0  # the caller's array: the state keeps what it was given
    assert state.points[0].tolist() == [0.0, 1.0]
    with pytest.raises(ValueError, match="read-only"):
        state.reference[1] = 0.0
    moved = state.replace(points=state.points + 1.0)
    assert not moved.points.flags.writeable and state.points[0].tolist() == [0.0, 1.0]

"""Segment-to-obstacle distances against brute force.

The closed forms of :func:`laptraj.solvers.obstacles.segment_distances` are
checked against the signed distance of 4001 points along every segment:
the exact minimum can never be above the sampled one, and no more below it
than the sampling step allows (the signed distance is 1-Lipschitz, so
between samples it falls by at most half a step times the segment length).
"""

from __future__ import annotations

import numpy as np
import pytest

from laptraj.constraints.system import Obstacle
from laptraj.solvers.obstacles import segment_distances

T = np.linspace(0.0, 1.0, 4001)


def sampled(points, ob):
    p0, e = points[:-1], np.diff(points, axis=0)
    along = p0[:, None] + T[None, :, None] * e[:, None]
    return ob.distance(along.reshape(-1, points.shape[1])).reshape(len(e), -1).min(axis=1)


def segments(d, m=200, seed=0):
    rng = np.random.default_rng(seed)
    points = 1.5 * rng.standard_normal((m, d))
    points[50:60, 0] = 0.3          # segments parallel to a face, inside its slab
    points[80:83] = points[79]      # zero-length segments
    points[120:124] = [0.1] * d     # a sample (and zero-length segments) inside
    return points


@pytest.mark.parametrize("d", [1, 2, 3, 5])
@pytest.mark.parametrize("shape", ["box", "sphere"])
def test_segment_distances_match_brute_force(d, shape):
    if shape == "box":
        ob = Obstacle("box", "o", lo=np.full(d, -0.7), hi=np.linspace(0.5, 1.5, d))
    else:
        ob = Obstacle("sphere", "o", center=np.linspace(-0.2, 0.3, d), radius=0.9)
    points = segments(d)
    dist, nearest, t = segment_distances(points, ob)
    brute = sampled(points, ob)
    length = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert np.all(dist <= brute + 1e-12)
    assert np.all(brute - dist <= 0.5 * (T[1] - T[0]) * length + 1e-12)
    # the returned point is on the segment at t, and its distance is the one returned
    np.testing.assert_allclose(nearest, points[:-1] + t[:, None] * np.diff(points, axis=0))
    np.testing.assert_allclose(ob.distance(nearest), dist, rtol=0, atol=1e-15)
    assert np.all((t >= 0) & (t <= 1))
    # both signs occur: segments crossing the obstacle and segments clear of it
    assert (dist < 0).any() and (dist > 0).any()


def test_box_depth_of_a_crossing_segment_is_exact():
    ob = Obstacle("box", "o", lo=np.array([0.0, 0.0]), hi=np.array([4.0, 2.0]))
    # a horizontal segment through the middle: deepest at 1 (the half height)
    points = np.array([[-1.0, 1.0], [5.0, 1.0], [5.0, 0.5], [2.0, 0.5]])
    dist, nearest, _ = segment_distances(points, ob)
    assert dist[0] == pytest.approx(-1.0, abs=1e-15)
    assert 1.0 <= nearest[0, 0] <= 3.0
    assert dist[1] == pytest.approx(1.0, abs=1e-15)     # its nearest point is the corner face
    assert dist[2] == pytest.approx(-0.5, abs=1e-15)    # ends inside, 0.5 from the bottom face


@pytest.mark.parametrize("shape", ["sphere", "box"])
@pytest.mark.parametrize("d", [2, 3])
def test_segment_distances_within_are_exact_near_and_a_lower_bound_far(d, shape):
    rng = np.random.default_rng(11 + d)
    points = np.cumsum(rng.standard_normal((400, d)), axis=0)
    centre = points[200]
    if shape == "sphere":
        ob = Obstacle("sphere", "test", center=centre, radius=1.5)
    else:
        ob = Obstacle("box", "test", lo=centre - [1.0, 2.0, 0.5][:d], hi=centre + 1.0)
    exact = segment_distances(points, ob)[0]
    for within in (0.0, 0.7, 3.0):
        dist, nearest, t = segment_distances(points, ob, within=within)
        near = exact < within
        np.testing.assert_array_equal(dist[near], exact[near])
        assert np.all(dist <= exact + 1e-12)                     # a lower bound everywhere
        assert np.all(dist[~near] >= within)                     # never mistaken for near
        assert (exact < within).sum() <= (dist < within).sum() < len(dist)

"""Metrics: known answers, brute-force cross-checks, strict JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from laptraj.errors import InputError
from laptraj.metrics import (
    METRIC_KEYS,
    compute_metrics,
    derivatives,
    discrete_frechet,
    hausdorff_distance,
    path_length,
    split_timed_columns,
)


def wave(n: int = 60, d: int = 2) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    cols = [10 * s, 2 * np.sin(2 * np.pi * s), np.cos(3 * s)][:d]
    return np.column_stack(cols)


def rotation(angle: float, d: int) -> np.ndarray:
    r = np.eye(d)
    c, s = math.cos(angle), math.sin(angle)
    r[:2, :2] = [[c, -s], [s, c]]
    return r


def brute_frechet(p: np.ndarray, q: np.ndarray) -> float:
    """The textbook recursion of Eiter and Mannila, cell by cell."""
    dist = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=2)
    c = np.full(dist.shape, np.inf)
    for i in range(len(p)):
        for j in range(len(q)):
            if i == 0 and j == 0:
                before = -np.inf
            else:
                before = min(c[i - 1, j] if i else np.inf, c[i, j - 1] if j else np.inf,
                             c[i - 1, j - 1] if i and j else np.inf)
            c[i, j] = max(before, dist[i, j])
    return float(c[-1, -1])


def brute_hausdorff(p: np.ndarray, q: np.ndarray) -> float:
    dist = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=2)
    return float(max(dist.min(axis=1).max(), dist.min(axis=0).max()))


# ------------------------------------------------------------- distances


def test_frechet_hand_computed_cases():
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert discrete_frechet(line, line + [0.0, 1.0]) == pytest.approx(1.0)
    # The detour through (1, 5) must be coupled with (0, 0) or (2, 0).
    detour = np.array([[0.0, 0.0], [1.0, 5.0], [2.0, 0.0]])
    assert discrete_frechet(line[[0, 2]], detour) == pytest.approx(math.sqrt(26.0))
    # Same points, opposite order: Hausdorff 0, Frechet the distance of the ends.
    assert hausdorff_distance(line, line[::-1]) == 0.0
    assert discrete_frechet(line, line[::-1]) == pytest.approx(2.0)
    assert discrete_frechet(line[:1], line) == pytest.approx(2.0)


def test_hausdorff_hand_computed_case():
    line = np.array([[0.0, 0.0], [2.0, 0.0]])
    detour = np.array([[0.0, 0.0], [1.0, 5.0], [2.0, 0.0]])
    assert hausdorff_distance(line, detour) == pytest.approx(math.sqrt(26.0))
    assert hausdorff_distance(detour, line) == pytest.approx(math.sqrt(26.0))


@pytest.mark.parametrize("seed", range(6))
def test_frechet_and_hausdorff_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    for _ in range(15):
        n, m = rng.integers(1, 14, size=2)
        d = int(rng.integers(1, 4))
        p, q = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        assert discrete_frechet(p, q) == pytest.approx(brute_frechet(p, q), rel=1e-14)
        assert discrete_frechet(q, p) == pytest.approx(brute_frechet(p, q), rel=1e-14)
        assert hausdorff_distance(p, q) == pytest.approx(brute_hausdorff(p, q), rel=1e-14)


def test_frechet_bounds_hausdorff():
    rng = np.random.default_rng(7)
    p = np.cumsum(rng.normal(size=(200, 2)), axis=0)
    q = p + rng.normal(scale=0.3, size=p.shape)
    assert discrete_frechet(p, q) >= hausdorff_distance(p, q)


def test_frechet_size_guard():
    p = np.zeros((30, 2))
    with pytest.raises(InputError, match=r"30 x 40 samples exceeds the limit of 1000 cells"):
        discrete_frechet(p, np.zeros((40, 2)), max_cells=1000)


def test_distances_refuse_mismatched_dimensions():
    with pytest.raises(InputError, match=r"Expected two point sets"):
        hausdorff_distance(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(InputError, match=r"Expected two point sets"):
        discrete_frechet(np.zeros((0, 2)), np.zeros((3, 2)))


# -------------------------------------------------------------- metrics


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("scale", [1.0, 0.37, 2.5])
def test_similar_copy_has_zero_shape_deviation(d, scale):
    reference = wave(80, d)
    moved = scale * reference @ rotation(0.7, d).T + np.arange(1, d + 1)
    m = compute_metrics(reference, moved)
    for key in ("angle_deviation_rms", "angle_deviation_max", "length_deviation_rms",
                "length_deviation_max"):
        assert m[key] == pytest.approx(0.0, abs=1e-12), key
    assert m["arap_cost"] == pytest.approx(0.0, abs=1e-20)
    assert m["path_length_ratio"] == pytest.approx(scale, rel=1e-12)


def test_mirrored_copy_keeps_unsigned_angles():
    reference = wave()
    m = compute_metrics(reference, reference * [1.0, -1.0])
    assert m["angle_deviation_max"] == pytest.approx(0.0, abs=1e-12)
    assert m["length_deviation_max"] == pytest.approx(0.0, abs=1e-12)


def test_translated_copy():
    reference = wave()
    m = compute_metrics(reference, reference + [3.0, 4.0])
    assert m["laplacian_deviation_max"] == pytest.approx(0.0, abs=1e-12)
    assert m["max_displacement"] == pytest.approx(5.0)
    assert m["hausdorff"] <= 5.0 + 1e-12
    assert m["frechet"] == pytest.approx(5.0)


def test_known_bend_angle_and_ratio():
    reference = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    bent = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])  # a right angle, ratio 2
    m = compute_metrics(reference, bent, mu=0.5)
    assert m["angle_deviation_max"] == pytest.approx(math.pi / 2)
    assert m["angle_deviation_rms"] == pytest.approx(math.pi / 2)
    assert m["length_deviation_max"] == pytest.approx(1.0)  # max(2/1, 1/2) - 1
    assert m["arap_cost"] == pytest.approx((math.pi / 2) ** 2 + 0.5 * 1.0)
    assert m["max_displacement_index"] == 2
    assert m["max_displacement"] == pytest.approx(math.sqrt(5.0))
    # Uniform L applied to the displacement D = [0, 0, (-1, 2)]: rows 0, (0.5, -1), (-1, 2).
    assert m["laplacian_deviation_max"] == pytest.approx(math.sqrt(5.0))
    assert m["laplacian_deviation_rms"] == pytest.approx(math.sqrt((1.25 + 5.0) / 3))
    assert m["path_length"] == pytest.approx(3.0)
    assert m["path_length_ratio"] == pytest.approx(1.5)


def test_constraint_errors():
    reference = wave()
    result = reference.copy()
    result[10] += [0.3, 0.4]
    m = compute_metrics(reference, result, [0, 10, -1], reference[[0, 10, -1]])
    assert m["constraints"] == 3
    assert m["constraint_error_max"] == pytest.approx(0.5)
    assert m["constraint_error_rms"] == pytest.approx(0.5 / math.sqrt(3))
    none = compute_metrics(reference, result)
    assert none["constraints"] == 0 and none["constraint_error_max"] is None


def test_keys_are_documented_and_json_is_strict():
    reference = wave()
    m = compute_metrics(reference, reference * 1.1, times=np.linspace(0, 2, 60), axes=["x", "y"])
    assert list(m)[: len(METRIC_KEYS)] == list(METRIC_KEYS)
    assert set(m) - set(METRIC_KEYS) == {"peak_velocity_x", "peak_velocity_y",
                                         "peak_acceleration_x", "peak_acceleration_y"}
    json.dumps(m, allow_nan=False)


def test_degenerate_inputs_give_none_not_nan():
    still = np.zeros((5, 2))  # a robot at standstill: zero path length
    m = compute_metrics(still, still)
    assert m["path_length_ratio"] is None
    json.dumps(m, allow_nan=False)
    one_d = compute_metrics(np.arange(5.0)[:, None], np.arange(5.0)[:, None] * 2)
    assert one_d["angle_deviation_rms"] is None and one_d["arap_cost"] is None
    assert one_d["path_length_ratio"] == pytest.approx(2.0)
    json.dumps(one_d, allow_nan=False)
    two = compute_metrics(np.eye(2), np.eye(2))
    assert two["angle_deviation_max"] is None
    json.dumps(two, allow_nan=False)


def test_frechet_left_out_above_the_guard():
    reference = wave(50)
    with pytest.warns(RuntimeWarning, match="frechet left out"):
        m = compute_metrics(reference, reference, frechet_max_cells=100)
    assert m["frechet"] is None
    json.dumps(m, allow_nan=False)


def test_metrics_refuse_bad_input():
    with pytest.raises(InputError, match=r"the result has 59 samples of 2 coordinates, "
                                         r"the reference 60 of 2"):
        compute_metrics(wave(), wave()[:-1])
    with pytest.raises(InputError, match="non-finite"):
        compute_metrics(wave(), np.full((60, 2), np.nan))
    with pytest.raises(InputError, match=r"Expected targets with shape \(1, 2\)"):
        compute_metrics(wave(), wave(), [0], [[1.0, 2.0, 3.0]])
    with pytest.raises(InputError, match="out of range"):
        compute_metrics(wave(), wave(), [60], [[1.0, 2.0]])
    with pytest.raises(InputError, match="mu"):
        compute_metrics(wave(), wave(), mu=-1.0)


# --------------------------------------------------------------- timing


def test_timing_from_finite_differences_is_exact_for_quadratic_motion():
    t = np.sort(np.random.default_rng(3).uniform(0, 2, 40))
    t[0], t[-1] = 0.0, 2.0
    points = np.column_stack([t**2, 3 * t])
    m = compute_metrics(points, points, times=t, axes=["x", "y"])
    assert m["duration"] == pytest.approx(2.0)
    assert m["derivatives"] == "finite-differences"
    assert m["peak_velocity_x"] == pytest.approx(4.0, rel=1e-9)
    assert m["peak_velocity_y"] == pytest.approx(3.0, rel=1e-9)
    assert m["peak_acceleration_x"] == pytest.approx(2.0, rel=1e-6)
    assert m["peak_acceleration_y"] == pytest.approx(0.0, abs=1e-6)


def test_timing_uses_given_columns():
    t = np.linspace(0, 1, 11)
    points = np.column_stack([t, t])
    v = np.full((11, 2), 7.0)
    a = np.full((11, 2), -9.0)
    m = compute_metrics(points, points, times=t, velocities=v, accelerations=a)
    assert m["derivatives"] == "columns"
    assert m["peak_velocity_x0"] == 7.0 and m["peak_acceleration_x1"] == 9.0
    with pytest.raises(InputError, match=r"`velocities` with shape \(11, 2\)"):
        derivatives(points, t, v[:3])


def test_split_timed_columns():
    columns = ["x", "y", "v_x", "v_y", "a_x", "a_y"]
    table = np.arange(12.0).reshape(2, 6)
    points, v, a = split_timed_columns(columns, table, ["x", "y"], "f.csv")
    assert points.tolist() == [[0, 1], [6, 7]] and v[0].tolist() == [2, 3] and a[1, 1] == 11
    points, v, a = split_timed_columns(["y", "x"], table[:, :2], ["x", "y"], "f.csv")
    assert points.tolist() == [[1, 0], [7, 6]] and v is None and a is None
    with pytest.raises(InputError, match=r"f.csv: has no column 'y'"):
        split_timed_columns(["x", "z"], table[:, :2], ["x", "y"], "f.csv")
    with pytest.raises(InputError, match=r"f.csv: has 'v_x' but no 'v_y'"):
        split_timed_columns(["x", "y", "v_x"], table[:, :3], ["x", "y"], "f.csv")
    with pytest.raises(InputError, match=r"f.csv: unexpected column 'gripper'"):
        split_timed_columns(["x", "y", "gripper"], table[:, :3], ["x", "y"], "f.csv")


def test_path_length():
    assert path_length([[0, 0], [3, 4], [3, 5]]) == pytest.approx(6.0)


# --------------------------------------------------- resampling, the original input


def test_resample_by_arc_length_on_an_unevenly_sampled_line():
    from laptraj.metrics import resample_by_arc_length

    # Samples at 0, 1, 1 (a duplicate), 4 and 10 along a line of direction (3, 4) / 5.
    along = np.array([0.0, 1.0, 1.0, 4.0, 10.0])
    line = along[:, None] * np.array([0.6, 0.8])
    fractions = np.array([0.0, 0.05, 0.1, 0.25, 0.7, 1.0])
    np.testing.assert_allclose(resample_by_arc_length(line, fractions),
                               (10.0 * fractions)[:, None] * [0.6, 0.8], atol=1e-14)
    still = np.zeros((4, 2))
    np.testing.assert_array_equal(resample_by_arc_length(still, [0.0, 0.5]), np.zeros((2, 2)))


def test_resampled_metrics_of_a_denser_copy_of_the_same_curve():
    from laptraj.metrics import resample_by_arc_length

    reference = wave(200)
    dense = resample_by_arc_length(reference, np.linspace(0.0, 1.0, 1777))
    with pytest.raises(InputError, match="compare sample by sample"):
        compute_metrics(reference, dense)
    m = compute_metrics(reference, dense, [0, 100], reference[[0, 100]], resample=True)
    assert m["comparison"] == ("arc-length resampling of the result's 1777 samples onto the "
                               "reference's 200")
    assert m["samples"] == 200
    # The dense copy lies on the reference polyline and cuts only its corners; the
    # constraint error is the distance of the targets from the dense polyline.
    from laptraj.metrics import distance_to_polyline

    assert m["constraint_error_max"] == max(distance_to_polyline(dense, reference[i])
                                            for i in (0, 100))
    assert m["constraint_error_max"] < 1e-6 * path_length(reference)
    assert m["path_length"] == pytest.approx(path_length(reference), rel=1e-4)
    assert m["max_displacement"] < 1e-3 * path_length(reference)
    assert compute_metrics(reference, reference)["comparison"] == "sample by sample"


def test_distance_to_polyline_against_brute_force():
    from laptraj.metrics import distance_to_polyline

    rng = np.random.default_rng(5)
    path = np.cumsum(rng.normal(size=(30, 3)), axis=0)
    point = rng.normal(size=3) * 3
    ts = np.linspace(0.0, 1.0, 20001)
    dense = np.concatenate([a + ts[:, None] * (b - a) for a, b in zip(path[:-1], path[1:],
                                                                     strict=True)])
    brute = np.linalg.norm(dense - point, axis=1).min()
    assert distance_to_polyline(path, point) == pytest.approx(brute, rel=1e-6)
    assert distance_to_polyline(path[:1], point) == pytest.approx(np.linalg.norm(path[0] - point))


def test_original_keys_against_a_known_similarity():
    from laptraj.metrics import ORIGINAL_KEYS
    from laptraj.stages.align import Similarity

    original = wave(50, 3)
    transform = Similarity(0.7, rotation(0.5, 3), np.array([1.0, -2.0, 0.5]))
    aligned = transform.apply(original)
    m = compute_metrics(aligned, aligned, original=original, alignment=transform,
                        axes=["x", "y", "z"])
    shift = np.linalg.norm(aligned - original, axis=1)
    assert m["original_displacement_max"] == pytest.approx(shift.max())
    assert m["original_displacement_rms"] == pytest.approx(math.sqrt(np.mean(shift**2)))
    assert m["alignment_scale"] == 0.7
    assert m["alignment_rotation_deg"] == pytest.approx(math.degrees(0.5))
    assert [m[f"alignment_translation_{a}"] for a in "xyz"] == [1.0, -2.0, 0.5]
    keys = [k.replace("{axis}", a) for k in ORIGINAL_KEYS for a in
            (("x", "y", "z") if "{axis}" in k else ("",))]
    assert list(m)[len(METRIC_KEYS):] == keys
    json.dumps(m, allow_nan=False)
    with pytest.raises(InputError, match=r"`original` with the shape of `result` \(50, 3\), "
                       r"got shape \(49, 3\)"):
        compute_metrics(aligned, aligned, original=original[:-1])

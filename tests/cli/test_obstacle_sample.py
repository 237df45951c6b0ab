"""The bundled obstacle example (README): the default pipeline goes around both obstacles.

The result is checked with geometry written here, independent of the
solver's own distance code: every sample and a fine sampling of every
segment keeps the clearance from the disc and the box.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.cli.helpers import invoke_in

pytest.importorskip("clarabel")

ROOT = Path(__file__).resolve().parents[2]
CENTER, RADIUS = np.array([20.4, 6.2]), 2.0
LO, HI = np.array([6.0, -20.5]), np.array([9.5, -17.0])
CLEARANCE = 0.5


def _read(path: Path) -> np.ndarray:
    rows = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    return np.loadtxt(rows[1:], delimiter=",", ndmin=2)


def _dense(points: np.ndarray, per_segment: int = 50) -> np.ndarray:
    """Samples plus ``per_segment`` evenly spaced points on every segment."""
    s = np.linspace(0.0, 1.0, per_segment, endpoint=False)
    p0, p1 = points[:-1], points[1:]
    inner = p0[:, None, :] + s[None, :, None] * (p1 - p0)[:, None, :]
    return np.vstack([inner.reshape(-1, 2), points[-1:]])


def test_the_bundled_obstacle_example_is_clear_and_meets_its_targets(tmp_path):
    out = tmp_path / "edited.csv"
    result = invoke_in(ROOT, ["edit", "samples/jshape.csv", "-c", "samples/jshape.obstacles.yaml",
                              "-o", out])
    assert result.exit_code == 0, result.output
    edited = _read(out)[:, 1:]
    recorded = _read(ROOT / "samples" / "jshape.csv")[:, 1:]
    assert edited.shape == recorded.shape
    np.testing.assert_allclose(edited[0], [19.62962963, 24.44444444], rtol=0, atol=1e-9)
    assert np.linalg.norm(edited[-1]) <= 0.5 + 1e-9
    points = _dense(edited)
    disc = np.linalg.norm(points - CENTER, axis=1) - RADIUS
    box = np.linalg.norm(np.maximum(np.maximum(LO - points, points - HI), 0.0), axis=1)
    assert disc.min() >= CLEARANCE - 1e-6
    assert box.min() >= CLEARANCE - 1e-6
    # The recorded path runs through both obstacles, so the edit had to move it.
    dense_recorded = _dense(recorded)
    assert (np.linalg.norm(dense_recorded - CENTER, axis=1) < RADIUS).any()
    assert np.all((dense_recorded > LO) & (dense_recorded < HI), axis=1).any()

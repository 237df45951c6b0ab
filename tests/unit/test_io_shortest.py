"""The numpy shortest-text formatter against repr and json.dumps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from laptraj.io import shortest


def _families(rng: np.random.Generator, m: int) -> dict[str, np.ndarray]:
    decimals = [float(f"{x:.{p}f}") for p, x in zip(rng.integers(0, 8, m).tolist(),
                                                    (rng.normal(size=m) * 10.0 ** rng.integers(
                                                        -3, 12, m)).tolist(), strict=True)]
    digits = [float(f"{x:.{p}e}") for p, x in zip(rng.integers(0, 17, m).tolist(),
                                                  (rng.normal(size=m) * 10.0 ** rng.integers(
                                                      -5, 16, m)).tolist(), strict=True)]
    bits = (rng.integers(0, 2**63, m, dtype=np.int64) >> 1).view(np.float64)
    near = 10.0 ** rng.integers(-5, 17, m) * (1 + rng.integers(-8, 8, m) * 2.0**-52)
    return {
        "plan-like": rng.normal(size=m) * 10,
        "wide": rng.normal(size=m) * 10.0 ** rng.integers(-6, 17, m),
        "bit patterns": bits[np.isfinite(bits)],
        "short decimals": np.array(decimals),
        "significant digits": np.array(digits),
        "whole numbers": rng.integers(-10**15, 10**15, m).astype(float),
        "thousandths": rng.integers(-10**6, 10**6, m) / 1000.0,
        "powers of ten and neighbours": near,
        "powers of two": 2.0 ** rng.integers(-20, 60, m) * rng.choice([-1.0, 1.0], m),
        "halves": (rng.integers(-10**6, 10**6, m) + 0.5) * 10.0 ** rng.integers(-5, 5, m),
        "neighbours": np.nextafter(rng.normal(size=m) * 10.0 ** rng.integers(-4, 15, m),
                                   rng.choice([-np.inf, np.inf], m)),
        "zeros and a few": rng.choice([0.0, -0.0, 1.5, -2.25, 1e-7, 1e300], m),
    }


@pytest.mark.parametrize("seed", [0, 1])
def test_every_family_is_repr(seed):
    rng = np.random.default_rng(seed)
    for name, values in _families(rng, 4000).items():
        got = shortest.json_numbers(values.reshape(-1, 1), rows=False).decode()
        assert got == "[" + ",".join(repr(v) for v in values.tolist()) + "]", name


@pytest.mark.parametrize("d", [1, 2, 3, 7])
def test_rows_are_json_dumps(d):
    rng = np.random.default_rng(d)
    values = np.concatenate(list(_families(rng, 60).values()))
    rng.shuffle(values)
    table = values[: len(values) // d * d].reshape(-1, d)
    assert shortest.json_numbers(table).decode() == json.dumps(table.tolist(),
                                                              separators=(",", ":"))


def test_chunks_and_repeated_shapes(monkeypatch):
    # Pieces of CHUNK numbers joined; the kept buffers serve the next call of a shape.
    monkeypatch.setattr(shortest, "CHUNK", 10)
    rng = np.random.default_rng(5)
    for _ in range(3):
        for d in (1, 2, 3):
            table = rng.normal(size=(23, d)) * 100
            table[rng.random(table.shape) < 0.1] = 0.0
            expected = json.dumps(table.tolist(), separators=(",", ":"))
            assert shortest.json_numbers(table).decode() == expected
            flat = table[:, :1]
            assert shortest.json_numbers(flat, rows=False).decode() == json.dumps(
                flat.ravel().tolist(), separators=(",", ":"))


def test_exact_reading_back_on_a_known_set():
    # repr's switch points, subnormals, the ends of the float range, signed zeros.
    values = np.array([0.0, -0.0, 1.0, -2.0, 1e-5, 1e-4, 0.0001234, 1e15, 1e16, 1.2345e17,
                       1e-7, 5e-324, 1.7976931348623157e308, 0.1, 1 / 3, -1e22, 1e21,
                       2.5e-10, 9.999999999999999e-05, 9999999999999998.0, 2.0**49,
                       2.0**49 - 0.5, 2.0**-13, np.nextafter(2.0**-13, 0), 0.30000000000000004])
    text = shortest.json_numbers(values.reshape(-1, 1), rows=False).decode()
    assert text == json.dumps(values.tolist(), separators=(",", ":"))
    assert json.loads(text) == values.tolist()

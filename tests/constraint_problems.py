"""Small problems shared by the constrained-Laplacian tests."""

from __future__ import annotations

import io

import numpy as np

from laptraj import Trajectory, read_constraints, resolve


def wave(n=40):
    """A smooth 2-D path of n samples (20 long, a sine of amplitude 3)."""
    s = np.linspace(0.0, 1.0, n)
    return np.column_stack([20.0 * s, 3.0 * np.sin(5.0 * s)])


def system_of(text, points):
    """The resolved constraint system of a constraints YAML ``text`` on ``points``."""
    t = Trajectory(tuple("xyz"[: points.shape[1]]), points, None)
    return resolve(read_constraints(io.StringIO(text), "c.yaml"), t)


def lowering_steps(X, free, rng, trials, lowers, scale=1.0, steps=(1e-3, 1e-4)):
    """A local-optimality probe: how many of the steps ``X + eps * scale * v`` (``trials``
    random unit directions ``v`` on the ``free`` samples, each ``eps`` of ``steps``) the
    predicate ``lowers`` accepts (the step is feasible and lowers the objective)."""
    count = 0
    for _ in range(trials):
        v = rng.standard_normal(X.shape) * free[:, None]
        v /= np.linalg.norm(v)
        for eps in steps:
            count += bool(lowers(X + eps * scale * v))
    return count

"""Shape-preserving post-processing: relaxed ARAP (seed paper IV-C) and SVD ARAP.

The relaxed ARAP objective (eqs 17-21) compares, at every interior sample
``i = 1 .. n-2``, the turning angle between the connection vectors
``c_{i-1} = p_i - p_{i-1}`` and ``c_i = p_{i+1} - p_i`` and the ratio of
their lengths with those of the reference::

    cost = sum_i theta_i^2 + mu * gamma_i^2
    theta_i = phi_ref,i - phi_mod,i                          (eq 19)
    gamma_i = max(r_ref,i / r_mod,i, r_mod,i / r_ref,i) - 1  (eq 20)

with ``phi = atan2(|c_{i-1} ^ c_i|, c_{i-1} . c_i)`` (eq 17, computed without
``arccos``, accurate everywhere) and ``r_i = |c_i| / |c_{i-1}|`` (eq 18).

Methods of :func:`arap`:

``"relaxed"``
    Minimizes eq 21 to convergence by Levenberg-Marquardt, in any d. The
    residuals are ``theta_i`` and ``sqrt(mu) * sign(l) * (exp(|l|) - 1)``
    with ``l = log r_mod - log r_ref``: the same squares as eq 20, but
    smooth (eq 20 itself has a ``|x|``-like kink at zero on which
    Gauss-Newton stalls). Each residual touches three consecutive samples,
    so the Gauss-Newton matrix is block pentadiagonal and every damped step
    is one banded Cholesky solve: O(n d^3) per iteration. When Gauss-Newton
    slows down (a nonzero-residual minimum) the second-order terms are
    added (Newton), which are just as banded. See :mod:`.lm` (d >= 3,
    torsion and the cone of eq 17; local minima).
``"relaxed-fast"``
    The paper's approximation (search space restricted per sample, active
    samples only, a gradient threshold): see :mod:`.fast`.
``"svd"``
    The classic as-rigid-as-possible local/global iteration (Sorkine and
    Alexa) on the polyline: a rotation per sample fitted by SVD to the
    reference edges around it, then a Laplacian solve for the positions. It
    converges linearly and slowly; it stops when a round moves no sample by
    more than ``SVD_STEP_TOLERANCE`` (2e-4) of the path length
    (:mod:`.svd`).

A closed path (``closed=True``, ``closed: true`` in a constraints file) has
a term at every sample, its neighbours taken cyclically, so the closing
segment ``p_0 - p_{n-1}`` is kept like any other: the terms are those of the
open polyline ``p_{n-1}, p_0, ..., p_{n-1}, p_0``, and the normal equations a
cyclic band, solved as an ordinary band in the order ``0, n-1, 1, n-2, ...``
(:mod:`.cyclic`). The relaxed methods only (``"svd"`` refuses a loop).

Trajectories whose samples (start and reference together) span fewer than
d dimensions, such as a planar edit in 3-D, are solved by the relaxed
methods in that subspace (:func:`.solve._subspace`).

Modules, in the order they build on each other:

``geometry``
    Connection vectors, turning angles (eq 17) and length ratios (eq 18);
    degenerate segments.
``objective``
    The terms of eq 21 (eqs 19-20) against a reference, and the cost.
``linearization``
    Residuals of eq 21 and their first and second derivatives.
``normal``
    The banded (Gauss-)Newton normal equations and Levenberg-Marquardt damping.
``cyclic``
    The same on a closed path (a cyclic band, reordered into a band).
``planar``
    The 2-D open-path system straight from the residuals (closed forms of
    the 2 x 2 blocks; the same matrix as ``linearization`` + ``normal``).
``lm``
    The exact solver (``"relaxed"``): Levenberg-Marquardt with the cone
    curvature of eq 17 in d >= 3, two descents in 2-D, coarse to fine at
    large n.
``fast``
    The paper's approximation (``"relaxed-fast"``).
``svd``
    SVD ARAP (``"svd"``).
``constrained``
    ``"relaxed"`` under tolerance balls, regions, bounds, directions and
    obstacles: the same descent with each step solved inside the constraints
    (open paths and loops: on a loop the ``cyclic`` normal equations, every
    segment kept clear, the closing one included).
``solve``
    :func:`arap`: input checks, the choice of method, the subspace reduction;
    :func:`arap_constrained`.

The pipeline stage (``(state, params) -> state``) is :mod:`laptraj.stages.arap`.
"""

from laptraj.solvers.arap.geometry import length_ratios, segment_angles
from laptraj.solvers.arap.objective import angle_deviations, arap_cost, ratio_deviations
from laptraj.solvers.arap.solve import METHODS, ArapReport, arap, arap_constrained, cost_gradient

__all__ = [
    "METHODS",
    "ArapReport",
    "angle_deviations",
    "arap",
    "arap_constrained",
    "arap_cost",
    "cost_gradient",
    "length_ratios",
    "ratio_deviations",
    "segment_angles",
]

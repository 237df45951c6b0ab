"""Numerical solvers on plain arrays, without pipeline state.

``arap``: relaxed ARAP (eqs 17-21) and SVD ARAP; the pipeline stages in
:mod:`laptraj.stages` are thin adapters over these.
``laplace``: the closed-form Laplacian solve for uniform weights and
:class:`~laptraj.solvers.laplace.LaplaceSystem` (factor once, solve many);
``banded``: the banded augmented solve for any weights.
"""

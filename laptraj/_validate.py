"""Input checks shared by the library's public functions.

Each check converts its argument (``np.asarray``), checks shape, dtype,
range and finiteness, and raises :class:`~laptraj.errors.InputError` or
:class:`~laptraj.errors.ConstraintError` with a message that names the
argument and says what was expected and what was given.
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import ConstraintError, InputError


def check_fixed(fixed, n: int) -> np.ndarray:
    """Held sample indices as a sorted unique int array; raise on bad values."""
    index = np.asarray(fixed).ravel()
    if index.size == 0:
        return np.zeros(0, dtype=np.intp)
    if not np.issubdtype(index.dtype, np.integer):
        raise InputError(f"`fixed` must hold integer indices, got dtype {index.dtype}")
    bad = index[(index < 0) | (index >= n)]
    if bad.size:
        raise ConstraintError(
            f"`fixed` index {int(bad[0])} is out of range: expected 0 <= index < {n}"
        )
    return np.unique(index.astype(np.intp))

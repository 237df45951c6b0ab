"""Run small banded LAPACK solves on one BLAS thread.

LAPACK's banded Cholesky (``dpbtrf``) with a bandwidth of a few
unknowns works column by column, one tiny BLAS-2 call per column. A
threaded OpenBLAS wakes its worker threads for every such call, and they
spin between calls: measured on relaxed ARAP at n = 1e5 (2 cores, shared),
2.2 s of CPU and 8.9 s wall with OpenBLAS's default threads against 1.0 s
and 4.2 s on one thread (n = 12 502: 8x less CPU), with identical results;
numpy's own OpenBLAS does the same for the dot products of long vectors.
:func:`one_blas_thread` sets every loaded OpenBLAS (numpy's and scipy's)
to one thread for the duration of a block and restores the previous count;
the libraries are looked up again whenever a module was imported since the
last look (scipy's OpenBLAS loads with ``scipy.linalg``'s wrappers, after
numpy's). Other BLAS libraries, or platforms without ``/proc/self/maps``, are left
as they are.
"""

from __future__ import annotations

import contextlib
import ctypes
import sys
from collections.abc import Iterator

#: How OpenBLAS builds name their thread controls: prefix + get/set + suffix
#: (scipy's wheels: ``scipy_openblas_get_num_threads``; numpy's 64-bit-index
#: build: ``scipy_openblas_get_num_threads64_``).
_NAMES = tuple((prefix, suffix) for prefix in ("scipy_openblas_", "openblas_")
               for suffix in ("", "64_"))


#: ``[len(sys.modules) at the last look, its controls]``: reading
#: ``/proc/self/maps`` takes about a millisecond, a length check nothing.
_FOUND: list = [-1, ()]


def _controls() -> tuple[tuple, ...]:
    """``(get, set)`` ctypes functions of every loaded OpenBLAS."""
    if _FOUND[0] != len(sys.modules):
        _FOUND[:] = [len(sys.modules), _look_up()]
    return _FOUND[1]


def _look_up() -> tuple[tuple, ...]:
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
    except OSError:
        return ()
    controls = []
    for path in sorted(paths):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in _NAMES:
            get = getattr(library, f"{prefix}get_num_threads{suffix}", None)
            put = getattr(library, f"{prefix}set_num_threads{suffix}", None)
            if get is not None and put is not None:
                get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                controls.append((get, put))
                break
    return tuple(controls)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Within the block, every loaded OpenBLAS runs on one thread."""
    controls = _controls()
    previous = [get() for get, _ in controls]
    for _, put in controls:
        put(1)
    try:
        yield
    finally:
        for (_, put), count in zip(controls, previous, strict=True):
            put(count)

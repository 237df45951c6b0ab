"""scipy's compiled LAPACK and BLAS wrappers, loaded without ``scipy.linalg``.

``scipy.linalg.lapack`` and ``scipy.linalg.blas`` re-export two extension
modules (``_flapack``, ``_fblas``), but importing either runs the whole
``scipy.linalg`` package: about half a second here, more than an edit's
solve. The extension modules themselves load in milliseconds and need only
numpy, so :func:`lapack` and :func:`blas` load them directly from scipy's
folder (found from its import spec: the ``scipy`` package itself is not
imported either), once per process, and fall back to the public modules when the
files are not found (another layout of scipy). The routines are the same
objects either way; the solvers call only the plain wrappers (``dgbtrf``,
``dgbtrs``, ``dpbtrf``, ``dpbtrs``, ``dpbsv``, ``dpttrf``, ``dpttrs``, ``dgesv``,
``dpotrf``, ``dpotrs``, ``dtrtrs``, ``dsbmv``), not the Python functions the public
modules add.

scipy's wheels link their own OpenBLAS, which starts its worker threads when
it loads, and a new worker spins for about a tenth of a second before it
sleeps: measured on an obstacle edit at n = 1000 (2 cores), 20 to 35 ms of
CPU time per process on the spinning thread, a third of the edit's own.
Every solver here runs scipy's routines on one thread anyway (banded and
small dense systems, :mod:`laptraj.solvers.blas_threads`), so in the
``laptraj`` command's process (:data:`ONE_THREAD`, set by the command line,
which owns its process) the library is loaded with
``OPENBLAS_NUM_THREADS=1`` unless a thread count is set in the environment
already (``OPENBLAS_NUM_THREADS``, ``GOTO_NUM_THREADS``, ``OMP_NUM_THREADS``:
OpenBLAS's own settings, then left as they are); the variable is removed
again once the library is loaded. In a program that uses laptraj as a
library, scipy's OpenBLAS keeps its own thread count (the program's later
dense scipy.linalg work may want every core), as it does when anything else
(``scipy.linalg``) loaded it first.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.machinery
import importlib.util
import os
import sys
import threading
from collections.abc import Iterator
from types import ModuleType

_MODULES: dict[str, ModuleType] = {}
_LOADING = threading.Lock()

#: Load scipy's OpenBLAS on one thread (set by the command line for its own process).
ONE_THREAD = False

#: The environment variables OpenBLAS reads its thread count from.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")

#: (extension module, public module, a routine the extension must have)
_LAPACK = ("_flapack", "lapack", "dgbtrf")
_BLAS = ("_fblas", "blas", "dsbmv")


def lapack() -> ModuleType:
    """scipy's LAPACK wrappers (the routines of ``scipy.linalg.lapack``)."""
    return _cached(_LAPACK)


def blas() -> ModuleType:
    """scipy's BLAS wrappers (the routines of ``scipy.linalg.blas``)."""
    return _cached(_BLAS)


def _cached(which: tuple[str, str, str]) -> ModuleType:
    module = _MODULES.get(which[0])
    if module is None:
        with _LOADING:  # one load at a time: it sets the environment for a moment
            module = _MODULES.get(which[0])
            if module is None:
                module = _MODULES[which[0]] = load(which)
    return module


def load(which: tuple[str, str, str]) -> ModuleType:
    """``scipy.linalg.<extension>`` loaded from its file, else ``scipy.linalg.<public>``."""
    extension, public, routine = which
    loaded = sys.modules.get("scipy.linalg." + extension)
    if loaded is not None:
        return loaded
    with _one_thread():
        return _load(extension, public, routine)


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """``OPENBLAS_NUM_THREADS=1`` for the block when :data:`ONE_THREAD`, unless a
    thread count is set already."""
    if not ONE_THREAD or any(name in os.environ for name in THREAD_VARIABLES):
        yield
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        os.environ.pop("OPENBLAS_NUM_THREADS", None)


def _load(extension: str, public: str, routine: str) -> ModuleType:
    try:
        module = _from_file(extension)
        getattr(module, routine)
        return module
    except (ImportError, OSError, StopIteration, AttributeError):
        return importlib.import_module("scipy.linalg." + public)


def _from_file(extension: str) -> ModuleType:
    # scipy's folder from its spec: importing the package would run its
    # __init__ (about 60 ms here: version parsing, test utilities, subprocess).
    found = importlib.util.find_spec("scipy")
    if found is None or not found.submodule_search_locations:
        raise ImportError("scipy is not installed")
    folder = os.path.join(list(found.submodule_search_locations)[0], "linalg")
    path = next(os.path.join(folder, extension + suffix)
                for suffix in importlib.machinery.EXTENSION_SUFFIXES
                if os.path.exists(os.path.join(folder, extension + suffix)))
    loader = importlib.machinery.ExtensionFileLoader("scipy.linalg." + extension, path)
    spec = importlib.util.spec_from_loader(loader.name, loader)
    if spec is None:
        raise ImportError("no module spec for " + path)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module

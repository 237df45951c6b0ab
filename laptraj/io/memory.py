"""Peak memory of large edits: freed blocks go back to the system at once.

glibc's allocator raises its mmap threshold each time a large block is
freed (up to 32 MiB), so the temporaries of a large read and solve end up
on its heap, which keeps them after they are freed: an edit of 1e6 x 3
samples held about 100 MB of freed memory when it started writing.
:func:`release_freed_memory` fixes the threshold at :data:`MMAP_BYTES` (blocks
of that size and more are mapped and unmapped on their own, as small
tables' are anyway) and the heap's trim threshold with it, once per process,
for large inputs only: a small file never loads :mod:`ctypes`. Where the C
library has no ``mallopt`` (macOS, musl's no-op) nothing changes. The
results are the same either way; only the resident size differs.
"""

from __future__ import annotations

#: Blocks of at least this many bytes are mapped on their own (glibc's mmap threshold).
MMAP_BYTES = 1 << 20
#: glibc's ``mallopt`` parameters.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

_done = False


def release_freed_memory() -> bool:
    """Have the C allocator return freed blocks of :data:`MMAP_BYTES` or more at once.

    Idempotent; returns whether the allocator took the setting.
    """
    global _done
    if _done:
        return True
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (ImportError, OSError, AttributeError):
        return False
    _done = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, MMAP_BYTES))
    return _done

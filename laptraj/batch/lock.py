"""One batch at a time per output folder, and no stale temporaries left from killed runs."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from laptraj.errors import InputError
from laptraj.io.atomic import remove_stale_temporaries, track_temporary, untrack_temporary

#: Hidden, in the output folder while a batch writes there; removed at the end.
LOCK_NAME = ".laptraj-batch.lock"


@contextlib.contextmanager
def output_lock(output_dir: str) -> Iterator[None]:
    """Hold an exclusive lock on ``output_dir`` (which must exist) for one batch run.

    A second batch on the same folder is refused at once instead of redoing
    the same files. The lock is an ``flock`` on a hidden file, released by
    the kernel when the process ends, even by ``kill -9``; a lock file left
    by a killed run is simply taken over.

    Raises
    ------
    InputError
        Another batch holds the lock.
    """
    import fcntl

    path = os.path.join(output_dir, LOCK_NAME)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise InputError(f"{output_dir}: another laptraj batch is writing to this "
                             "folder; wait for it to finish or choose another folder") from None
        try:  # the previous holder may have removed the file after we opened it
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    track_temporary(path)  # removed on SIGTERM as well
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        untrack_temporary(path)
        os.close(fd)


def remove_stale(output_dir: str) -> list[str]:
    """Remove temporaries of killed writers anywhere under ``output_dir`` (resume)."""
    removed: list[str] = []
    for folder, dirs, _ in os.walk(output_dir, followlinks=False):
        dirs.sort()
        removed += remove_stale_temporaries(folder)
    return removed

"""Writing outputs whole: atomic replace for regular files, straight through otherwise.

What a path names decides how it is written:

- a regular file, or a name that does not exist yet: the data goes to a
  temporary file in the same folder, which is renamed over the target only
  after the last byte was written; readers see the old file or the whole new
  one, never a mix. On any error (or SIGINT/SIGTERM in the command line) the
  temporary file is removed and the target is left untouched.
- a symbolic link: it is followed to its final target, and that target is
  replaced atomically as above; the link itself stays a link.
- anything else (a character device such as ``/dev/null`` or ``/dev/full``, a
  FIFO, a socket, or a name for an open descriptor such as ``/dev/stdout``,
  ``/dev/fd/N`` or ``/proc/self/fd/N``): it is opened and written straight
  through, never replaced. Writes cannot be atomic there; a write error (for
  example ENOSPC from ``/dev/full``) is an :class:`~laptraj.errors.OutputError`.

Every error names the path as the caller gave it, never a temporary name.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import re
import stat
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import IO, Any, Literal, overload

from laptraj.errors import OutputError

# The process umask, read once: os.umask can only be read by setting it, which
# is not safe while other threads create files.
_UMASK = os.umask(0o022)
os.umask(_UMASK)

#: Temporary files are named ``.<target>.<pid>.<random>.tmp``; the process id lets
#: :func:`remove_stale_temporaries` tell a crashed writer's leftovers from a live one's.
_TEMP = re.compile(r"^\..*\.(?P<pid>[0-9]+)\.[0-9a-f]{8}\.tmp$", re.DOTALL)
_TEMP_EXTRA = len(".") + len(".4294967295.01234567.tmp")

# Temporary files of writes in progress, removed by cleanup_temporaries().
_LIVE: set[str] = set()


_DESCRIPTOR = re.compile(r"^/(?:dev/(?P<std>stdin|stdout|stderr)|dev/fd/(?P<fd>[0-9]+)|"
                         r"proc/(?P<pid>[^/]+)/fd/(?P<pfd>[0-9]+))$")


def _descriptor(path: str) -> tuple[bool, int | None]:
    """Whether ``path`` (or a link on its way) names an open descriptor, and which of ours.

    ``/dev/stdout`` is ``(True, 1)``; ``/proc/<other pid>/fd/3`` is ``(True, None)``.
    """
    for _ in range(40):
        absolute = os.path.abspath(path)
        match = _DESCRIPTOR.match(absolute)
        if match:
            if match["std"]:
                return True, ("stdin", "stdout", "stderr").index(match["std"])
            if match["fd"]:
                return True, int(match["fd"])
            own = match["pid"] in ("self", "thread-self", str(os.getpid()))
            return True, int(match["pfd"]) if own else None
        if not os.path.islink(absolute):
            break
        path = os.path.join(os.path.dirname(absolute), os.readlink(absolute))
    return False, None


def _straight_through(path: str) -> bool:
    """Whether ``path`` must be written in place rather than replaced."""
    if _descriptor(path)[0]:
        return True
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # nothing there (a file on the way)
        return False
    return not stat.S_ISREG(mode) and not stat.S_ISDIR(mode)


_NAME_MAX: dict[str, int] = {}


def _name_max(folder: str) -> int:
    """The file system's name length limit in ``folder`` (asked once per folder that
    answers; 255 for one that does not, such as a folder that does not exist yet)."""
    found = _NAME_MAX.get(folder)
    if found is None:
        try:
            found = os.pathconf(folder, "PC_NAME_MAX")
        except (OSError, ValueError):
            return 255
        if len(_NAME_MAX) >= 64:
            _NAME_MAX.clear()
        _NAME_MAX[folder] = found
    return found


def _temporary_name(folder: str, base: str) -> str:
    """A hidden temporary name next to ``base`` that is itself a valid name.

    The target's name is shortened in the temporary name when the whole would
    exceed the file system's name limit, so any valid output name can be written.
    """
    raw = os.fsencode(base)
    room = max(1, _name_max(folder) - _TEMP_EXTRA)
    stem = os.fsdecode(raw[:room])
    return f".{stem}.{os.getpid()}.{os.urandom(4).hex()}.tmp"  # not secrets: it imports hmac


def _message(exc: OSError) -> str:
    return exc.strerror or str(exc)


@contextlib.contextmanager
def _reported(path: str, doing: str) -> Iterator[None]:
    """Turn an OSError into an OutputError naming the user's ``path``."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"{path}: cannot {doing}: {_message(exc)}") from None


def _wrap(raw: IO[bytes], binary: bool) -> IO[Any]:
    if binary:
        return raw
    return io.TextIOWrapper(raw, encoding="utf-8", newline="")  # type: ignore[arg-type]


@overload
def write_atomic(path: str | os.PathLike, write: Callable[[IO[str]], object], *,
                 binary: Literal[False] = ...) -> None: ...
@overload
def write_atomic(path: str | os.PathLike, write: Callable[[IO[bytes]], object], *,
                 binary: Literal[True]) -> None: ...
def write_atomic(path: str | os.PathLike, write: Callable[[IO[Any]], object], *,
                 binary: bool = False) -> None:
    """Write ``path`` whole: atomically for regular files, straight through for devices.

    Parameters
    ----------
    path : str or os.PathLike
        The output as the user named it (see the module docstring for devices,
        FIFOs and symbolic links).
    write : callable
        Receives an open stream: UTF-8 text (``newline=""``) by default, bytes
        with ``binary=True``. If it raises, the target is left untouched (for a
        regular file) and the exception propagates.
    binary : bool
        Give ``write`` a binary stream.

    Raises
    ------
    OutputError
        The output cannot be created or written (missing folder, a folder in
        its place, no space left, ...); the message names ``path``.
    """
    with written_before(path, write, binary=binary):
        pass


@contextlib.contextmanager
def written_before(path: str | os.PathLike, write: Callable[[IO[Any]], object], *,
                   binary: bool = False) -> Iterator[None]:
    """Write ``path`` before the body runs; put it in place only if the body succeeds.

    For an output that must not outlive another one (a report beside the
    result it describes): a regular file (or a new name) is written whole to
    its temporary file before the body runs, so a write error (no space, a
    missing folder) stops the command before anything else is written; it is
    renamed over ``path`` when the body returns and removed when it raises. A
    device, FIFO or descriptor cannot be held back: it is written straight
    through before the body (a ``/dev/full`` fails there, never replaced).
    Errors as :func:`write_atomic`.
    """
    path = os.fspath(path)
    new = _new_name(path)
    if not new:
        _check_path(path)
        if _straight_through(path):
            _write_through(path, write, binary)
            yield
            return
    tmp, target = _write_temporary(path, write, binary, new)
    try:
        yield
        with _reported(path, "write"):
            os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        _LIVE.discard(tmp)


def _new_name(path: str) -> bool:
    """Whether ``path`` names nothing yet (not even a broken link) and no descriptor.

    Such a name is a new regular file in an existing or missing folder: one
    ``lstat`` decides what the other checks would (no folder, device, FIFO or
    link in its place), and the name itself is the final target.
    """
    if not path or path.endswith(os.sep) or _DESCRIPTOR.match(os.path.abspath(path)):
        return False
    try:
        os.lstat(path)
    except FileNotFoundError:
        return True
    except OSError:  # a file on the way (ENOTDIR), a loop, ...: the general checks say
        return False
    return False


def _check_path(path: str) -> None:
    if not path or path.endswith(os.sep) or os.path.isdir(path):
        raise OutputError(f"{path}: names a folder; give a file name for the output")


def _write_temporary(path: str, write: Callable[[IO[Any]], object],
                     binary: bool, new: bool = False) -> tuple[str, str]:
    """Write the temporary file of a regular-file output; return it and the final target.

    ``new``: ``path`` names nothing yet (:func:`_new_name`), so it is its own
    target and has no mode to keep. The temporary is registered in ``_LIVE``
    (removed on SIGTERM); on any error it is removed and the error propagates.
    """
    # A symbolic link: replace what it points to (a new name is no link).
    target = os.path.abspath(path) if new else os.path.realpath(path)
    folder = os.path.dirname(target)
    try:
        tmp = os.path.join(folder, _temporary_name(folder, os.path.basename(target)))
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        if not os.path.isdir(folder):
            raise OutputError(f"{path}: the folder {os.path.dirname(os.path.abspath(path))} "
                              "does not exist") from None
        raise OutputError(f"{path}: cannot write: {_message(exc)}") from None
    _LIVE.add(tmp)
    try:
        with _wrap(os.fdopen(fd, "wb"), binary) as stream, _reported(path, "write"):
            write(stream)
            stream.flush()
        with _reported(path, "write"):
            mode = 0o666 & ~_UMASK if new else _mode_of(target)
            os.chmod(tmp, mode)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        _LIVE.discard(tmp)
        raise
    return tmp, target


def _mode_of(target: str) -> int:
    """The permission bits an output keeps: the target's, else the umask's default."""
    try:
        return os.stat(target).st_mode & 0o7777
    except FileNotFoundError:
        return 0o666 & ~_UMASK


def _render(write: Callable[[IO[Any]], object], binary: bool) -> bytes:
    """Run ``write`` into memory, so a failing writer leaves no partial output."""
    buffer = io.BytesIO()
    stream = _wrap(buffer, binary)
    write(stream)
    stream.flush()
    data = buffer.getvalue()
    if not binary:
        stream.detach()  # type: ignore[attr-defined]  # a TextIOWrapper
    return data


def _write_through(path: str, write: Callable[[IO[Any]], object], binary: bool) -> None:
    """Write a device, FIFO or descriptor name in place (no temporary, no rename).

    The output is rendered first, so nothing reaches the device if ``write`` fails.
    """
    data = _render(write, binary)
    fd = _descriptor(path)[1]
    with _reported(path, "open for writing"):
        if fd is not None:
            # Our own descriptor (/dev/stdout): write to it as it is open, so
            # `>> log` appends and nothing truncates what the shell opened.
            if fd == 1 and sys.stdout is not None:
                sys.stdout.flush()
            fd = os.dup(fd)
        else:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        with _reported(path, "write"):
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
    finally:
        with _reported(path, "write"):
            os.close(fd)


def stdout_closed() -> bool:
    """Whether standard output was closed when the program started.

    Python leaves ``sys.stdout`` None then; the command line puts an object
    there whose writes fail (so help and version fail too) and that says so
    with a true ``closed_descriptor`` attribute.
    """
    return sys.stdout is None or bool(getattr(sys.stdout, "closed_descriptor", False))


def write_stdout(write: Callable[[IO[Any]], object], *, binary: bool = False) -> None:
    """Write an output to standard output whole, reporting a closed or full stdout.

    The output is rendered first, so nothing is written if ``write`` fails.
    """
    data = _render(write, binary)
    stdout = sys.stdout
    if stdout is None or stdout_closed():
        raise OutputError("<stdout>: standard output is closed; give an output file with -o")
    with _reported("<stdout>", "write"):
        buffer = getattr(stdout, "buffer", None)
        if buffer is None:
            stdout.write(data.decode("utf-8"))
        else:
            stdout.flush()
            write_whole(buffer, data)
        stdout.flush()


def write_whole(out: IO[bytes], data: bytes) -> None:
    """Write and flush all of ``data``: a raw stream (stdout under ``python -u`` or
    ``PYTHONUNBUFFERED``) may take only part of it, as a pipe whose reader leaves does."""
    view = memoryview(data)
    while view:
        written = out.write(view)
        if written is None:  # a non-blocking stream that is full
            raise BlockingIOError(11, "the reader does not keep up")
        view = view[written:]
    out.flush()


def write_all_atomic(outputs: Sequence[tuple[str | os.PathLike, Callable[[IO[Any]], object], bool]]
                     ) -> None:
    """Write several outputs all or nothing: every file is written before any is replaced.

    ``outputs`` holds ``(path, write, binary)``. Each regular-file output is
    written to its temporary file first; only when all of them succeeded are
    they renamed into place (a rename needs no space, so a full disk or a
    failing writer leaves every old file as it was). Devices and FIFOs among
    the outputs are written straight through before the renames, so one that
    fails (``/dev/full``) leaves every file as it was too.
    """
    staged: list[tuple[str, str, str]] = []  # (user's path, temporary, target)
    through: list[tuple[str, bytes]] = []
    try:
        for path, write, binary in outputs:
            path = os.fspath(path)
            _check_path(path)
            if _straight_through(path):
                through.append((path, _render(write, binary)))
                continue
            tmp, target = _write_temporary(path, write, binary)
            staged.append((path, tmp, target))
        for path, data in through:
            _write_through(path, functools.partial(_put, data=data), True)
        for path, tmp, target in staged:
            with _reported(path, "write"):
                os.replace(tmp, target)
            _LIVE.discard(tmp)
    except BaseException:
        for _, tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            _LIVE.discard(tmp)
        raise


def _put(stream: IO[bytes], data: bytes) -> None:
    stream.write(data)


def track_temporary(path: str) -> None:
    """Have :func:`cleanup_temporaries` remove ``path`` too (a lock file, ...)."""
    _LIVE.add(path)


def untrack_temporary(path: str) -> None:
    _LIVE.discard(path)


def forget_temporaries() -> None:
    """In a forked worker: the parent's temporaries (and lock) are not this process's."""
    _LIVE.clear()


def cleanup_temporaries() -> None:
    """Remove the temporary files of writes still in progress (for a signal handler)."""
    for tmp in list(_LIVE):
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        _LIVE.discard(tmp)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, OSError):
        return False
    return True


def remove_stale_temporaries(folder: str | os.PathLike) -> list[str]:
    """Remove temporaries left in ``folder`` by writers that no longer run.

    Only names of this module's pattern (``.<name>.<pid>.<random>.tmp``) whose
    process is gone are removed (a killed run, ``kill -9``); a live writer's are
    kept. Returns the removed paths.
    """
    folder = os.fspath(folder)
    removed: list[str] = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = _TEMP.match(name)
        if match and not _alive(int(match["pid"])):
            path = os.path.join(folder, name)
            with contextlib.suppress(OSError):
                if stat.S_ISREG(os.lstat(path).st_mode):
                    os.unlink(path)
                    removed.append(path)
    return removed


def move_into_place(built: str, target: str, aside: str) -> None:
    """Rename the finished ``built`` to ``target``; an existing target is moved to ``aside``.

    When the last rename fails the old target is put back, so ``target`` is
    either the old one or the new one, never missing. The caller removes ``aside``.
    """
    old = None
    if os.path.lexists(target):
        old = aside
        os.rename(target, old)
    try:
        os.rename(built, target)
    except OSError:
        if old is not None:
            os.rename(old, target)
        raise

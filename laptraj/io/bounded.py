"""Bounded reading of text inputs: chunks, early errors, a size and a line-length cap.

A text input (CSV, YAML; trajectories, constraints, pipeline files) is read
in chunks of :data:`CHUNK` bytes through :class:`BoundedReader`, which stops
with one :class:`~laptraj.errors.InputError` naming the file as soon as

- a NUL byte appears (``/dev/zero``, a binary file given as text),
- a line is longer than :data:`limits.max_line` bytes (a 50 MB one-line file),
- the input is larger than :data:`limits.max_bytes` (``/dev/urandom``, an
  endless pipe),

(and a compressed binary input may unpack to at most ``limits.max_unpacked``),

so bounded memory and time are spent before the error, never the whole
stream. ``laptraj --max-input-size SIZE`` raises (or lowers) the size cap and
the line cap with it.
"""

from __future__ import annotations

import io
from typing import IO

from laptraj._records import record
from laptraj.errors import InputError

CHUNK = 1 << 20


@record
class Limits:
    """The caps for text inputs (module-wide; the command line may change them)."""

    max_bytes: int = 1 << 30      # 1 GiB: a CSV of about 15 million 3-D samples
    max_line: int = 16 << 20      # 16 MiB: any real row or YAML line is far shorter

    @property
    def max_unpacked(self) -> int:
        """The most a compressed binary input (an ``.npz`` archive, a Parquet table) may
        unpack to: a quarter of the size cap (256 MiB, 3.4e7 float64 values by default,
        about the numbers of a CSV file at the size cap). Compression and run-length
        encoding store millions of equal numbers in a few kilobytes."""
        return self.max_bytes // 4

    def set_size(self, size: int) -> None:
        """Set the size cap; the line cap follows (it never exceeds the size)."""
        self.max_bytes = size
        self.max_line = max(CHUNK, min(size, max(Limits.max_line, size // 64)))


#: The limits in force.
limits = Limits()


def parse_size(text: str) -> int:
    """``"2G"``, ``"500M"``, ``"64k"``, ``"1000000"`` -> bytes (powers of 1024)."""
    units = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}
    body = text.strip().lower().removesuffix("b").removesuffix("i")
    unit = body[-1] if body and body[-1] in units else ""
    number = body[: len(body) - len(unit)]
    if not number.isdigit() or len(number) > 15:
        raise ValueError(f"expected a size such as 2G, 500M or 1000000, got {text!r}")
    value = int(number) * units[unit]
    if value < 1:
        raise ValueError("the size must be at least 1 byte")
    return value


def read_capped(stream: IO[bytes], source: str) -> bytes:
    """The whole of a binary input that is not a regular file (stdin, a FIFO, a device).

    Read in chunks and refused with one error past :data:`limits.max_bytes`:
    ``/dev/zero`` or ``/dev/urandom`` given as ``--format npy`` (or ``parquet``)
    would otherwise be read until memory runs out. A regular file is bounded by its
    size and left to its format's reader.
    """
    chunks: list[bytes] = []
    total = 0
    while chunk := stream.read(CHUNK):
        total += len(chunk)
        if total > limits.max_bytes:
            raise InputError(f"{source}: larger than {limits.max_bytes} bytes, the limit for "
                             "inputs that are not regular files (raise it with laptraj "
                             "--max-input-size SIZE)")
        chunks.append(chunk)
    return b"".join(chunks)


class BoundedReader(io.RawIOBase):
    """A binary input stream that enforces :data:`limits` while it is read."""

    def __init__(self, raw: IO[bytes], source: str) -> None:
        self.raw = raw
        self.source = source
        self.total = 0
        self.line = 0  # bytes since the last newline
        self.newlines: int | None = 0  # None: not counted (after a read to the end)
        self._ahead = b""

    def readable(self) -> bool:
        return True

    def _check(self, chunk: bytes, uncounted: list[bytes] | None = None) -> bytes:
        """Check a chunk just read; its newlines are counted unless ``uncounted`` is given.

        ``uncounted``: the chunks read since the count (kept by the caller, which
        joins them); only a NUL byte's message needs their newlines.
        """
        nul = chunk.find(b"\0")
        if nul >= 0:
            where = self.source
            if self.newlines is not None:
                before = sum(part.count(b"\n") for part in uncounted or ())
                line = self.newlines + before + chunk.count(b"\n", 0, nul) + 1
                where += f":{line}"
            raise InputError(f"{where}: not UTF-8 text (a NUL byte at offset "
                             f"{self.total + nul}: a binary file?)")
        self.total += len(chunk)
        if uncounted is None and self.newlines is not None:
            self.newlines += chunk.count(b"\n")
        if self.total > limits.max_bytes:
            raise InputError(f"{self.source}: larger than {limits.max_bytes} bytes, the "
                             "limit for text inputs (raise it with laptraj "
                             "--max-input-size SIZE)")
        # Chunks are at most CHUNK <= max_line bytes, so a line too long can only
        # span chunks: tracking the bytes since the last newline is enough.
        first = chunk.find(b"\n")
        if first < 0:
            self.line += len(chunk)
        else:
            if self.line + first > limits.max_line:
                self.line += first
            else:
                self.line = len(chunk) - chunk.rfind(b"\n") - 1
        if self.line > limits.max_line:
            raise InputError(f"{self.source}: a line longer than {limits.max_line} bytes, the "
                             "limit for text inputs (raise it with laptraj "
                             "--max-input-size SIZE)")
        return chunk

    def _raw_read(self, n: int, uncounted: list[bytes] | None = None) -> bytes:
        data = self.raw.read(min(n, CHUNK))
        return self._check(data, uncounted) if data else b""

    def peek(self, n: int = 1) -> bytes:
        while len(self._ahead) < n:
            more = self._raw_read(max(n - len(self._ahead), CHUNK))
            if not more:
                break
            self._ahead += more
        return self._ahead[:n]

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            return self._read_all()
        parts = [self._ahead]
        have = len(self._ahead)
        while have < n:
            chunk = self._raw_read(n - have)
            if not chunk:
                break
            parts.append(chunk)
            have += len(chunk)
        self._ahead = b"".join(parts)
        out, self._ahead = self._ahead[:n], self._ahead[n:]
        return out

    def _read_all(self) -> bytes:
        """The rest of the input, to its end. Its newlines are counted only for a NUL
        byte's message (from the chunks held until they are joined)."""
        parts = [self._ahead] if self._ahead else []
        self._ahead = b""
        fresh: list[bytes] = []
        while True:
            chunk = self._raw_read(CHUNK, fresh)
            if not chunk:
                break
            fresh.append(chunk)
        if fresh:  # a terminal may give more after an end: its lines are then not known
            self.newlines = None
        parts += fresh
        return parts[0] if len(parts) == 1 else b"".join(parts)

    def readinto(self, buffer) -> int:  # type: ignore[no-untyped-def]
        data = self.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)


def read_text_bounded(stream: IO[bytes], source: str, encoding: str = "utf-8-sig") -> str:
    """The whole text of a binary input, within :data:`limits`; not UTF-8 is an error."""
    data = BoundedReader(stream, source).read()
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(f"{source}:{line}: not UTF-8 text") from None

"""Binary inputs read within bounds: one error, never a MemoryError.

- A NumPy or Parquet input that is not a regular file (a pipe, a device) is read
  within the size cap: ``laptraj edit /dev/zero --format npy`` read until memory
  ran out; now it is refused once it passes ``--max-input-size`` (1 GiB by
  default), while a regular file is left to its format's reader and a pipe
  within the cap reads as before.
- An ``.npy`` (or ``.npz`` member) whose header promises more data than the file
  holds is refused before numpy allocates the array (a 1 kB file claiming shape
  (1e11, 2) was a 1.46 TiB allocation and a MemoryError traceback).
"""

from __future__ import annotations

import contextlib
import io
import os
import threading
import zipfile

import numpy as np
import pytest

from laptraj.errors import InputError
from laptraj.io import bounded, registry


def _pipe(data: bytes):
    """A pipe's read end, ``data`` written into it by a thread (until the reader stops)."""
    read_fd, write_fd = os.pipe()

    def feed() -> None:
        with contextlib.suppress(BrokenPipeError), os.fdopen(write_fd, "wb") as stream:
            stream.write(data)

    thread = threading.Thread(target=feed, daemon=True)
    thread.start()
    return os.fdopen(read_fd, "rb"), thread


def _npy(n: int) -> bytes:
    out = io.BytesIO()
    np.save(out, np.column_stack([np.linspace(0.0, 1.0, n), np.zeros(n)]))
    return out.getvalue()


@pytest.mark.parametrize("fmt", ["npy", "parquet"])
def test_a_pipe_past_the_size_cap_is_one_error(monkeypatch, fmt):
    monkeypatch.setattr(bounded.limits, "max_bytes", 1 << 20)
    stream, thread = _pipe(_npy(1 << 17))  # 2 MiB
    with stream, pytest.raises(InputError) as caught:
        registry.load(stream, "<stdin>", fmt)
    thread.join(5)
    assert str(caught.value) == (
        "<stdin>: larger than 1048576 bytes, the limit for inputs that are not regular "
        "files (raise it with laptraj --max-input-size SIZE)")


def test_a_pipe_within_the_cap_reads_as_a_file(monkeypatch, tmp_path):
    monkeypatch.setattr(bounded.limits, "max_bytes", 1 << 20)
    data = _npy(1000)
    stream, thread = _pipe(data)
    with stream:
        piped = registry.load(stream, "<stdin>", "npy").trajectory
    thread.join(5)
    (tmp_path / "a.npy").write_bytes(data)
    with open(tmp_path / "a.npy", "rb") as stream:
        stored = registry.load(stream, "a.npy", "npy").trajectory
    np.testing.assert_array_equal(piped.points, stored.points)
    assert piped.points.shape == (1000, 2)


def test_a_regular_file_is_not_held_to_the_cap(monkeypatch, tmp_path):
    monkeypatch.setattr(bounded.limits, "max_bytes", 100)
    (tmp_path / "a.npy").write_bytes(_npy(1000))
    with open(tmp_path / "a.npy", "rb") as stream:
        assert registry.load(stream, "a.npy", "npy").trajectory.n == 1000


def _forged(shape, payload: bytes) -> bytes:
    """An .npy whose header claims ``shape`` (float64) over ``payload``."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        out, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return out.getvalue() + payload


def _load(data: bytes):
    return registry.load(io.BytesIO(data), "a.npy", "npy")


def test_a_forged_shape_is_refused_before_anything_is_allocated():
    with pytest.raises(InputError) as caught:
        _load(_forged((10**11, 2), b"\0" * 1000))  # numpy would allocate 1.46 TiB
    assert str(caught.value) == ("a.npy: not a readable NumPy file: truncated: the header "
                                 "gives shape (100000000000, 2) (1600000000000 bytes of "
                                 "data), the file holds 1000")


def test_a_truncated_npy_and_an_npz_member_name_what_is_missing():
    whole = _npy(50)
    with pytest.raises(InputError) as caught:
        _load(whole[:-8])
    assert str(caught.value) == ("a.npy: not a readable NumPy file: truncated: the header "
                                 "gives shape (50, 2) (800 bytes of data), the file holds 792")
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("x.npy", _forged((10**11,), b"\0" * 80))
        z.writestr("y.npy", _forged((10,), b"\0" * 80))
    with pytest.raises(InputError) as caught:
        registry.load(io.BytesIO(archive.getvalue()), "a.npz", "npz")
    assert str(caught.value) == ("a.npz: 'x': not a readable NumPy file: truncated: the "
                                 "header gives shape (100000000000,) (800000000000 bytes of "
                                 "data), the file holds 80")
    assert _load(whole).trajectory.n == 50  # the whole file reads

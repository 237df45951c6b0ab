"""An archive that unpacks to more than the input size cap is refused before it is unpacked.

A small ``.npz`` of deflated zeros unpacks to gigabytes (a 1.2 MB archive held
5e7 x 3 samples, 1.2 GB, and the edit then ran out of memory). The sizes the
archive declares bound what its members can unpack to; their sum is held to
``--max-input-size`` (1 GiB by default), like a text input.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest

from laptraj.errors import InputError
from laptraj.io import bounded, registry
from laptraj.io.registry import ReadOptions
from tests.cli.helpers import invoke_in

N = 200_000  # 3 columns of float64: 4.8 MB unpacked, a few kB deflated


def _zeros_archive() -> bytes:
    buffer = io.BytesIO()
    z = np.zeros(N)
    z[-1] = 1.0
    np.savez_compressed(buffer, x=np.zeros(N), y=np.zeros(N), z=z)
    return buffer.getvalue()


def _unpacked(data: bytes) -> int:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return sum(info.file_size for info in archive.infolist())


def test_an_archive_unpacking_past_the_cap_is_one_error(monkeypatch):
    data = _zeros_archive()
    total = _unpacked(data)
    assert len(data) < total // 10  # a bomb in miniature
    monkeypatch.setattr(bounded.limits, "max_bytes", total - 1)
    with pytest.raises(InputError) as info:
        registry.load(io.BytesIO(data), "demo.npz", None, ReadOptions())
    assert str(info.value) == (
        f"demo.npz: the archive unpacks to {total} bytes, more than {total - 1}, the limit "
        "for inputs (raise it with laptraj --max-input-size SIZE)")


def test_an_archive_at_the_cap_is_read(monkeypatch):
    data = _zeros_archive()
    monkeypatch.setattr(bounded.limits, "max_bytes", _unpacked(data))
    loaded = registry.load(io.BytesIO(data), "demo.npz", None, ReadOptions())
    assert loaded.trajectory.points.shape == (N, 3)
    assert loaded.trajectory.points[-1, 2] == 1.0


def test_the_command_line_refuses_the_archive_and_writes_nothing(tmp_path, monkeypatch):
    data = _zeros_archive()
    (tmp_path / "demo.npz").write_bytes(data)
    (tmp_path / "moves.yaml").write_text("constraints:\n  - {index: 0, position: [0, 0, 0]}\n")
    monkeypatch.setattr(bounded.limits, "max_bytes", 1 << 20)
    result = invoke_in(tmp_path, ["edit", "demo.npz", "-c", "moves.yaml", "-o", "out.npz"])
    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr == (
        f"Error: demo.npz: the archive unpacks to {_unpacked(data)} bytes, more than 1048576, "
        "the limit for inputs (raise it with laptraj --max-input-size SIZE)\n")
    assert not (tmp_path / "out.npz").exists()

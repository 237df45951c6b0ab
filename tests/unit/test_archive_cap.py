"""An archive that unpacks to more than the input size cap is refused before it is unpacked.

A small ``.npz`` of deflated zeros unpacks to gigabytes (a 1.2 MB archive held
5e7 x 3 samples, 1.2 GB, and the edit then ran out of memory). The sizes the
archive declares bound what its members can unpack to; their sum is held to a
quarter of ``--max-input-size`` (256 MiB by default). A Parquet table is held to
the same bound, its values counted from its footer at 8 bytes each: run-length
encoding stores 5e7 equal numbers in a few hundred kilobytes.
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
    monkeypatch.setattr(bounded.limits, "max_bytes", 4 * (total - 1))
    with pytest.raises(InputError) as info:
        registry.load(io.BytesIO(data), "demo.npz", None, ReadOptions())
    assert str(info.value) == (
        f"demo.npz: the archive unpacks to {total} bytes, more than {total - 1}, the limit "
        "for compressed inputs (a quarter of laptraj --max-input-size SIZE, which raises it)")


def test_an_archive_at_the_cap_is_read(monkeypatch):
    data = _zeros_archive()
    monkeypatch.setattr(bounded.limits, "max_bytes", 4 * _unpacked(data))
    loaded = registry.load(io.BytesIO(data), "demo.npz", None, ReadOptions())
    assert loaded.trajectory.points.shape == (N, 3)
    assert loaded.trajectory.points[-1, 2] == 1.0


def test_the_command_line_refuses_the_archive_and_writes_nothing(tmp_path, monkeypatch):
    data = _zeros_archive()
    (tmp_path / "demo.npz").write_bytes(data)
    (tmp_path / "moves.yaml").write_text("constraints:\n  - {index: 0, position: [0, 0, 0]}\n")
    monkeypatch.setattr(bounded.limits, "max_bytes", 4 << 20)
    result = invoke_in(tmp_path, ["edit", "demo.npz", "-c", "moves.yaml", "-o", "out.npz"])
    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr == (
        f"Error: demo.npz: the archive unpacks to {_unpacked(data)} bytes, more than 1048576, "
        "the limit for compressed inputs (a quarter of laptraj --max-input-size SIZE, which "
        "raises it)\n")
    assert not (tmp_path / "out.npz").exists()


def test_the_default_cap_is_a_quarter_of_the_size_cap():
    assert bounded.Limits().max_unpacked == 1 << 28  # 256 MiB: 3.4e7 float64 values
    # 5e7 two-column samples (800 MB unpacked) are refused by default
    assert bounded.Limits().max_unpacked < 5e7 * 2 * 8


def _equal_numbers_table(rows: int) -> bytes:
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    buffer = io.BytesIO()
    zeros = np.zeros(rows)
    pq.write_table(pa.table({"t": np.arange(rows, dtype=float), "x": zeros, "y": zeros}),
                   buffer, compression="zstd")
    return buffer.getvalue()


def test_a_parquet_table_of_more_values_than_the_cap_is_one_error(monkeypatch):
    data = _equal_numbers_table(N)
    values = 3 * N
    assert len(data) < values * 8 // 10  # the zero columns take almost nothing
    monkeypatch.setattr(bounded.limits, "max_bytes", 4 * (values * 8 - 8))
    with pytest.raises(InputError) as info:
        registry.load(io.BytesIO(data), "demo.parquet", None, ReadOptions())
    assert str(info.value) == (
        f"demo.parquet: the table holds {values} values ({values * 8} bytes as numbers), more "
        f"than {values * 8 - 8}, the limit for compressed inputs (a quarter of laptraj "
        "--max-input-size SIZE, which raises it)")
    monkeypatch.setattr(bounded.limits, "max_bytes", 4 * values * 8)
    loaded = registry.load(io.BytesIO(data), "demo.parquet", None, ReadOptions())
    assert loaded.trajectory.points.shape == (N, 2)

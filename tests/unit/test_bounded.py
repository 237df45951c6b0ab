"""Bounded reading: /dev/zero, endless streams and one-line giants end early with one error."""

from __future__ import annotations

import io
import os
import subprocess
import sys

import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj.errors import InputError
from laptraj.io.bounded import CHUNK, BoundedReader, limits, parse_size
from tests.cli.test_edit_errors import BIG, check_failure, populate, snapshot


class Endless(io.RawIOBase):
    """An endless text stream ('1,2\\n' forever) that counts what was read."""

    def __init__(self, line: bytes = b"1,2\n") -> None:
        self.line, self.served = line, 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = len(buffer)
        data = (self.line * (n // len(self.line) + 1))[:n]
        buffer[:n] = data
        self.served += n
        return n


@pytest.fixture
def small_limits(monkeypatch):
    monkeypatch.setattr(limits, "max_bytes", 4 * CHUNK)
    monkeypatch.setattr(limits, "max_line", CHUNK)


def test_an_endless_stream_stops_at_the_size_cap(small_limits):
    raw = Endless()
    with pytest.raises(InputError, match=r"^<stdin>: larger than 4194304 bytes.*--max-input-size"):
        BoundedReader(raw, "<stdin>").read()
    assert raw.served <= 5 * CHUNK  # bounded: never the whole stream


def test_an_endless_line_stops_at_the_line_cap(small_limits):
    raw = Endless(b"1,")
    with pytest.raises(InputError, match=r"^f\.csv: a line longer than 1048576 bytes"):
        BoundedReader(raw, "f.csv").read()
    assert raw.served <= 2 * CHUNK + 1


@pytest.mark.parametrize("offset", [0, 5, CHUNK - 1, CHUNK, 3 * CHUNK + 7])
def test_a_nul_byte_is_found_in_any_chunk_with_its_line(offset):
    data = bytearray((b"1,2\n" * (offset // 4 + 2 * CHUNK))[: offset + CHUNK])
    data[offset] = 0
    line = data.count(b"\n", 0, offset) + 1
    with pytest.raises(InputError, match=rf"^f\.csv:{line}: not UTF-8 text \(a NUL byte at "
                                         rf"offset {offset}"):
        BoundedReader(io.BytesIO(bytes(data)), "f.csv").read()


def test_reads_of_any_size_and_peeks_give_the_same_bytes():
    data = os.urandom(3 * CHUNK + 123).replace(b"\0", b"a")
    data = b"\n".join(data[i:i + 1000] for i in range(0, len(data), 1000))
    reader = BoundedReader(io.BytesIO(data), "f")
    assert reader.peek(10) == data[:10]
    parts = [reader.read(7), reader.read(CHUNK + 5), reader.peek(3), reader.read()]
    assert parts[0] + parts[1] + parts[3] == data
    assert parts[2] == parts[3][:3]


@pytest.mark.parametrize("text, value", [("1000", 1000), ("64k", 65536), ("2M", 2 << 20),
                                         ("1G", 1 << 30), ("3GiB", 3 << 30), ("1t", 1 << 40)])
def test_sizes(text, value):
    assert parse_size(text) == value


@pytest.mark.parametrize("text", ["", "G", "1.5G", "-1", "0", "1Q", "9" * 30])
def test_bad_sizes(text):
    with pytest.raises(ValueError):
        parse_size(text)


@pytest.mark.parametrize("where", ["traj", "constraints", "config"])
@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_as_an_input_fails_at_once(where, device, tmp_path, monkeypatch):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    args = {"traj": [device, "-c", "moves.yaml"],
            "constraints": ["traj.csv", "-c", device],
            "config": ["traj.csv", "-c", "moves.yaml", "--config", device]}[where]
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, ["edit", *args, "-o", "out.csv"], catch_exceptions=False)

    class Outcome:
        code, stdout, stderr = result.exit_code, result.stdout, result.stderr

    # /dev/urandom: a NUL byte within the first few hundred bytes, or bytes
    # that are not UTF-8; either way one error naming the device, at once.
    check_failure(Outcome, 1, [device])
    assert snapshot(tmp_path) == before


def test_the_command_line_option_sets_the_cap(tmp_path):
    populate(tmp_path, {"big.csv": BIG})
    assert len(BIG) > 4096
    run = [sys.executable, "-m", "laptraj_cli.main"]
    small = subprocess.run([*run, "--max-input-size", "4k", "edit", "big.csv", "-c", "moves.yaml"],
                           cwd=tmp_path, capture_output=True, timeout=60)
    assert small.returncode == 1
    assert small.stderr.decode().strip() == (
        "Error: big.csv: larger than 4096 bytes, the limit for text inputs "
        "(raise it with laptraj --max-input-size SIZE)")
    ok = subprocess.run([*run, "--max-input-size", "1M", "edit", "big.csv", "-c", "moves.yaml"],
                        cwd=tmp_path, capture_output=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([*run, "--max-input-size", "lots", "edit", "big.csv"], cwd=tmp_path,
                         capture_output=True, timeout=60)
    assert bad.returncode == 2 and b"--max-input-size" in bad.stderr


@pytest.mark.parametrize("offset", [CHUNK + 7, 2 * CHUNK + 1])
def test_a_nul_byte_after_a_peek_and_partial_reads_has_its_line(offset):
    data = bytearray((b"1,2\n" * (offset // 4 + CHUNK))[: offset + CHUNK])
    data[offset] = 0
    line = data.count(b"\n", 0, offset) + 1
    reader = BoundedReader(io.BytesIO(bytes(data)), "f.csv")
    assert reader.peek(2) == b"1,"
    assert reader.read(2) == b"1,"
    with pytest.raises(InputError, match=rf"^f\.csv:{line}: not UTF-8 text \(a NUL byte at "
                                         rf"offset {offset}"):
        reader.read()


class MoreAfterEnd(io.RawIOBase):
    """A terminal-like stream: an end of input, then more (with a NUL byte)."""

    def __init__(self):
        self.pieces = [b"t,x\n0,1\n", b"", b"1,\x002\n"]

    def readable(self):
        return True

    def read(self, n=-1):
        return self.pieces.pop(0) if self.pieces else b""


def test_a_nul_byte_after_an_end_of_input_is_refused_without_a_line():
    reader = BoundedReader(MoreAfterEnd(), "<stdin>")
    assert reader.read() == b"t,x\n0,1\n"
    with pytest.raises(InputError, match=r"^<stdin>: not UTF-8 text \(a NUL byte at offset 10"):
        reader.read()

"""Writing outputs whole: regular files replaced atomically, devices and FIFOs written through.

What the README promises under "What laptraj guarantees": a regular file is
replaced atomically (old or whole new, never a mix, no temporary left behind);
a symbolic link is followed and its target replaced; devices, FIFOs and
descriptor names (``/dev/stdout``, ``/proc/self/fd/N``) are never replaced;
errors name the user's path; SIGTERM cleans up like SIGINT.
"""

from __future__ import annotations

import io
import os
import stat
import subprocess
import sys
import textwrap
import threading

import pytest

from laptraj.errors import OutputError
from laptraj.io.atomic import (
    cleanup_temporaries,
    remove_stale_temporaries,
    write_atomic,
    write_stdout,
)


def listing(folder) -> list[str]:
    return sorted(os.listdir(folder))


def test_text_mode_writes_utf8_without_newline_translation(tmp_path):
    out = tmp_path / "out.csv"
    write_atomic(out, lambda s: s.write("x,é\r\n1,2\n"))
    assert out.read_bytes() == "x,é\r\n1,2\n".encode()
    assert listing(tmp_path) == ["out.csv"]


def test_binary_mode_receives_a_byte_stream(tmp_path):
    out = tmp_path / "out.npy"
    data = bytes(range(256)) * 3

    def write(stream):
        assert "b" in stream.mode
        stream.write(data)

    write_atomic(out, write, binary=True)
    assert out.read_bytes() == data
    assert listing(tmp_path) == ["out.npy"]


@pytest.mark.parametrize("binary", [False, True])
def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path, binary):
    out = tmp_path / "out.csv"
    out.write_bytes(b"old")

    def write(stream):
        stream.write(b"new" if binary else "new")
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        write_atomic(out, write, binary=binary)
    assert out.read_bytes() == b"old"
    assert listing(tmp_path) == ["out.csv"]


def test_the_mode_of_an_existing_file_is_kept(tmp_path):
    out = tmp_path / "out.csv"
    out.write_text("old")
    os.chmod(out, 0o640)
    write_atomic(out, lambda s: s.write("new"))
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o640


def test_a_symlinked_output_replaces_its_target_and_stays_a_link(tmp_path):
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "data.csv"
    target.write_text("old")
    link = tmp_path / "out.csv"
    link.symlink_to(target)
    write_atomic(link, lambda s: s.write("new"))
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new"
    assert listing(tmp_path) == ["out.csv", "real"]
    assert listing(tmp_path / "real") == ["data.csv"]


def test_a_chain_of_relative_links_and_a_dangling_link(tmp_path):
    (tmp_path / "b.csv").symlink_to("c.csv")  # dangling: c.csv does not exist yet
    (tmp_path / "a.csv").symlink_to("b.csv")
    write_atomic(tmp_path / "a.csv", lambda s: s.write("new"))
    assert (tmp_path / "a.csv").is_symlink() and (tmp_path / "b.csv").is_symlink()
    assert (tmp_path / "c.csv").read_text() == "new"


def test_a_fifo_is_written_through_not_replaced(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()), daemon=True)
    reader.start()
    write_atomic(fifo, lambda s: s.write("x,y\n1,2\n"))
    reader.join(10)
    assert received == [b"x,y\n1,2\n"]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert listing(tmp_path) == ["pipe"]


def test_dev_null_stays_a_device():
    before = os.stat("/dev/null")
    write_atomic("/dev/null", lambda s: s.write("data\n"))
    write_atomic("/dev/null", lambda s: s.write(b"data\n"), binary=True)
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode)
    assert (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs Linux /dev/full")
@pytest.mark.parametrize("binary", [False, True])
def test_a_full_device_is_one_error_naming_it(binary):
    with pytest.raises(OutputError, match=r"^/dev/full: cannot write: No space left on device$"):
        write_atomic("/dev/full", lambda s: s.write(b"x" if binary else "x"), binary=binary)
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


class _Partial(io.RawIOBase):
    """A raw stdout (``python -u``) that takes at most 1000 bytes a write."""

    def __init__(self):
        self.data = b""

    def writable(self):
        return True

    def write(self, view):
        self.data += bytes(view[:1000])
        return min(len(view), 1000)


def test_an_unbuffered_stdout_gets_the_whole_output(monkeypatch):
    """Only the first part reached stdout (the rest was dropped) and the exit status was 0."""
    raw = _Partial()
    monkeypatch.setattr(sys, "stdout", io.TextIOWrapper(raw, write_through=True))
    payload = "".join(f"{i},{i * i}\n" for i in range(3000))
    write_stdout(lambda s: s.write(payload))
    assert raw.data == payload.encode()


def test_a_reader_leaving_an_unbuffered_stdout_early_is_one_error(tmp_path):
    (tmp_path / "line.csv").write_text("x,y\n0,0\n1,0\n2,1\n")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "laptraj_cli.main", "retime", "line.csv",
                             "--duration", "10", "--dt", "0.001"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.read(10) == b"t,x,y,v_x,"
    proc.stdout.close()  # as `| head -1` does, with 500 kB still to come
    err = proc.stderr.read()
    assert (proc.wait(timeout=60), err) == (1, b"Error: <stdout>: cannot write: Broken pipe\n")


def test_a_failing_writer_sends_nothing_to_a_device(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)

    def write(stream):
        stream.write("half")
        raise ValueError("boom")

    # Nothing opens the FIFO (which would block without a reader): the output is
    # rendered before the device is opened.
    with pytest.raises(ValueError, match="boom"):
        write_atomic(fifo, write)


def test_a_descriptor_name_is_written_through(tmp_path):
    """``/proc/self/fd/1`` and ``/dev/stdout`` name the open stdout: never replaced."""
    out = tmp_path / "captured.csv"
    code = textwrap.dedent("""
        from laptraj.io.atomic import write_atomic
        write_atomic("/proc/self/fd/1", lambda s: s.write("a\\n"))
        write_atomic("/dev/stdout", lambda s: s.write("b\\n"))
    """)
    with open(out, "wb") as stdout:
        proc = subprocess.run([sys.executable, "-c", code], stdout=stdout,
                              stderr=subprocess.PIPE, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes() == b"a\nb\n"
    assert listing(tmp_path) == ["captured.csv"]


def test_a_name_at_the_length_limit_can_be_written(tmp_path):
    name = "a" * (os.pathconf(tmp_path, "PC_NAME_MAX") - 4) + ".csv"
    write_atomic(tmp_path / name, lambda s: s.write("x"))
    assert listing(tmp_path) == [name]


def test_a_long_multibyte_name_is_shortened_safely_in_the_temporary(tmp_path):
    name = "é" * 120 + ".csv"  # 244 bytes: the temporary name must cut inside it
    write_atomic(tmp_path / name, lambda s: s.write("x"))
    assert listing(tmp_path) == [name]


@pytest.mark.parametrize("given", ["newdir/", "newdir/x.csv", "sub/"])
def test_errors_name_the_path_as_given(tmp_path, given, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    with pytest.raises(OutputError) as info:
        write_atomic(given, lambda s: s.write("x"))
    message = str(info.value)
    assert message.startswith(f"{given}: ")
    assert ".tmp" not in message
    assert listing(tmp_path) == ["sub"]


def test_an_unwritable_folder_names_the_output(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root may write anywhere")
    folder = tmp_path / "ro"
    folder.mkdir()
    os.chmod(folder, 0o500)
    try:
        with pytest.raises(OutputError, match=r"ro/out.csv: cannot write: Permission denied"):
            write_atomic(folder / "out.csv", lambda s: s.write("x"))
    finally:
        os.chmod(folder, 0o700)


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path):
    dead = dead_pid()
    stale = f".out.csv.{dead}.0123abcd.tmp"
    live = f".out.csv.{os.getpid()}.0123abcd.tmp"
    for name in (stale, live, "out.csv", ".other.tmp", f".x.{dead}.zz.tmp"):
        (tmp_path / name).write_text("x")
    removed = remove_stale_temporaries(tmp_path)
    assert removed == [str(tmp_path / stale)]
    assert listing(tmp_path) == sorted([live, "out.csv", ".other.tmp", f".x.{dead}.zz.tmp"])


def test_temporaries_match_the_stale_pattern(tmp_path):
    seen = []

    def write(stream):
        seen.extend(listing(tmp_path))
        stream.write("x")

    write_atomic(tmp_path / "out.csv", write)
    assert len(seen) == 1 and seen[0].startswith(".out.csv.") and seen[0].endswith(".tmp")
    # While the writer lives its temporary is not stale:
    (tmp_path / seen[0]).write_text("x")
    assert remove_stale_temporaries(tmp_path) == []
    cleanup_temporaries()


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
def test_sigterm_during_a_write_removes_the_temporary(tmp_path, signame):
    """The command line's handler unwinds like SIGINT: no temporary, old file intact."""
    out = tmp_path / "out.csv"
    out.write_text("old")
    code = textwrap.dedent(f"""
        import os, signal, sys
        from laptraj_cli.main import install_signal_handlers
        from laptraj.io.atomic import write_atomic
        install_signal_handlers()
        def write(stream):
            stream.write("half")
            os.kill(os.getpid(), signal.{signame})
            stream.write("never reached")
        write_atomic(sys.argv[1], write)
    """)
    proc = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True,
                          timeout=60)
    import signal

    assert proc.returncode == 128 + getattr(signal, signame), proc.stderr
    assert b"Traceback" not in proc.stderr
    assert out.read_text() == "old"
    assert listing(tmp_path) == ["out.csv"]


def test_write_all_atomic_replaces_nothing_unless_everything_was_written(tmp_path):
    from laptraj.io.atomic import write_all_atomic

    for name in ("a.csv", "b.csv", "c.png"):
        (tmp_path / name).write_bytes(b"old " + name.encode())

    def full(stream):
        stream.write("par")
        raise OSError(28, "No space left on device")

    with pytest.raises(OutputError, match=r"b\.csv: cannot write: No space left on device"):
        write_all_atomic([(tmp_path / "a.csv", lambda s: s.write("new"), False),
                          (tmp_path / "b.csv", full, False),
                          (tmp_path / "c.png", lambda s: s.write(b"new"), True)])
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == {
        "a.csv": b"old a.csv", "b.csv": b"old b.csv", "c.png": b"old c.png"}
    write_all_atomic([(tmp_path / "a.csv", lambda s: s.write("new"), False),
                      (tmp_path / "c.png", lambda s: s.write(b"\x89new"), True)])
    assert (tmp_path / "a.csv").read_bytes() == b"new"
    assert (tmp_path / "c.png").read_bytes() == b"\x89new"
    assert listing(tmp_path) == ["a.csv", "b.csv", "c.png"]


def test_a_new_name_gets_the_umask_mode_and_no_temporary_is_left(tmp_path):
    old = os.umask(0o027)
    os.umask(old)
    import laptraj.io.atomic as atomic

    write_atomic(tmp_path / "new.csv", lambda s: s.write(b"1\n"), binary=True)
    assert (tmp_path / "new.csv").read_bytes() == b"1\n"
    assert stat.S_IMODE(os.stat(tmp_path / "new.csv").st_mode) == 0o666 & ~atomic._UMASK
    assert listing(tmp_path) == ["new.csv"]


def test_a_new_name_under_a_linked_folder_is_written_in_the_linked_folder(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "via").symlink_to(tmp_path / "real")
    write_atomic(tmp_path / "via" / "out.csv", lambda s: s.write("x"))
    assert (tmp_path / "real" / "out.csv").read_text() == "x"
    assert listing(tmp_path / "real") == ["out.csv"]


@pytest.mark.parametrize("where", ["missing/out.csv", "file.csv/out.csv"])
def test_a_new_name_in_a_missing_folder_or_under_a_file_is_one_error(tmp_path, where):
    (tmp_path / "file.csv").write_text("keep")
    with pytest.raises(OutputError, match=r"out\.csv: (the folder .* does not exist|cannot)"):
        write_atomic(tmp_path / where, lambda s: s.write("x"))
    assert listing(tmp_path) == ["file.csv"]
    assert (tmp_path / "file.csv").read_text() == "keep"

"""The ``laptraj`` command group.

Commands are imported only when they run, so ``laptraj edit`` never pays
for the imports of ``plot`` (matplotlib), ``retime`` (toppra) or ``batch``
(dask).
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import importlib
import io
import os
import signal
import sys

import click

from laptraj import __version__

#: name -> (module inside laptraj_cli, command object name, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "edit": ("edit", "edit", "Move constrained samples and keep the trajectory's shape."),
    "retime": ("retime", "retime", "Give a path timing: quintic splines or TOPPRA."),
    "batch": ("batch", "batch", "Run one pipeline on every trajectory file in a folder."),
    "metrics": ("metrics", "metrics", "Measure an edit: constraint error, shape deviation."),
    "plot": ("plot", "plot", "Draw reference and results overlaid (png, svg, pdf)."),
    "compare": ("compare", "compare", "Run several methods on one input and report."),
    "replan": ("replan", "replan", "Re-edit for target updates streamed as JSON lines."),
}


class LazyGroup(click.Group):
    """A group whose commands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[name]
        return getattr(importlib.import_module(f"{__package__}.{module}"), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, help_text) for name, (_, _, help_text) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _max_input_size(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
    from laptraj.io.bounded import limits, parse_size

    if value is not None:
        try:
            limits.set_size(parse_size(value))
        except ValueError as exc:
            raise click.BadParameter(str(exc)) from None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="laptraj")
@click.option("--max-input-size", metavar="SIZE", callback=_max_input_size, expose_value=False,
              is_eager=True, help="Largest text input (CSV, YAML) read, e.g. 4G (default 1G; "
                                  "lines up to 16M, or SIZE/64 when larger; a compressed .npz "
                                  "or Parquet input unpacks to at most SIZE/4).")
def cli() -> None:
    """Edit recorded robot trajectories while keeping their shape.

    Move chosen samples of a trajectory (new start, new goal, a via point)
    and let the rest follow: similarity alignment, Laplacian editing, and
    post-processing stages, from files or shell pipelines. Data goes to
    stdout only; messages go to stderr. Exit status: 0 success, 1 bad input
    or failed solve, 2 usage error (batch: 3 when some files failed).
    """


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM/SIGHUP: remove the temporary files of writes in progress, then exit.

    Exiting at once (rather than raising into whatever code runs) never turns
    the signal into a traceback; existing outputs are untouched because only
    a finished temporary is ever renamed over them.
    """
    from laptraj.io.atomic import cleanup_temporaries

    signal.signal(signum, signal.SIG_DFL)
    cleanup_temporaries()
    os._exit(128 + signum)


def install_signal_handlers() -> None:
    """Make SIGTERM and SIGHUP clean up like SIGINT (temporary files are removed)."""
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), _terminate)


def _fill_closed_descriptors() -> None:
    """Put /dev/null on a closed stdin/stdout/stderr.

    Otherwise the next file opened would become descriptor 1 and receive what
    is meant for stdout. ``main`` then puts a :class:`_ClosedStdout` on
    ``sys.stdout``, so data output and help are refused.
    """
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


class _ClosedStdout(io.TextIOBase):
    """Stands for a closed stdout: every write fails, so help and data alike are refused."""

    closed_descriptor = True

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return False

    def write(self, text: str) -> int:
        if not text:
            return 0
        raise OSError(errno.EBADF, "standard output is closed")


def _stdout_failed(exc: OSError) -> int:
    """Report a full or broken stdout as one Error: line; quiet the exit-time flush."""
    with contextlib.suppress(OSError, AttributeError, ValueError):
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    with contextlib.suppress(OSError, AttributeError):
        sys.stdout.flush()
    with contextlib.suppress(OSError, AttributeError):
        print(f"Error: <stdout>: cannot write: {exc.strerror or exc}",
              file=sys.stderr)
    return 1


def main() -> None:  # pragma: no cover - console entry point (tested via subprocess)
    _fill_closed_descriptors()
    # The command owns its process: scipy's OpenBLAS (banded and small systems
    # only) loads without worker threads, which spin for a tenth of a second.
    from laptraj.solvers import lapack

    lapack.ONE_THREAD = True
    if sys.stdout is None:  # closed at start: --help and --version fail too, not silently
        sys.stdout = _ClosedStdout()
    install_signal_handlers()
    code: int | str | None = 0
    try:
        cli.main(prog_name="laptraj")
    except SystemExit as exc:
        code = exc.code
    except OSError as exc:  # click's own output (help, version) to a full stdout
        code = _stdout_failed(exc)
    try:
        if sys.stdout is not None:
            sys.stdout.flush()
    except OSError as exc:
        code = code or _stdout_failed(exc)
    exit_now(code)


def exit_now(code: int | str | None) -> None:
    """End the process as ``sys.exit(code)`` would, without tearing the interpreter down.

    Freeing every module and object of numpy, click and laptraj at exit costs
    about as much CPU as a sixth of the command's start-up, and a command has
    nothing left to do then: its outputs are written and closed, stdout and
    stderr are flushed here and the ``atexit`` handlers run here. While another
    (non-daemon) thread runs, the normal exit waits for it.
    """
    threading = sys.modules.get("threading")
    if threading is not None and any(
            t.is_alive() and not t.daemon and t is not threading.main_thread()
            for t in threading.enumerate()):
        sys.exit(code)
    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:  # sys.exit prints any other value and exits with status 1
        with contextlib.suppress(OSError, ValueError, AttributeError):
            print(code, file=sys.stderr)
        status = 1
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            stream.flush()
    os._exit(status & 0xFF)


if __name__ == "__main__":  # pragma: no cover
    main()

"""Helpers shared by the commands: reading inputs, writing outputs, errors."""

from __future__ import annotations

import contextlib
import functools
import io
import math
import os
import re
import sys
import warnings
from collections.abc import Callable, Iterator
from typing import IO, Any

import click

from laptraj.errors import InputError, LaptrajError, LaptrajWarning
from laptraj.report import warning_text

STDIO = "-"
#: Longest Error: line printed.
MESSAGE_LIMIT = 600


def one_line(text: str) -> str:
    """``text`` on one line: line breaks and other control characters escaped (``\\n``).

    A file name may contain a newline; printed raw it would split an
    ``Error:`` or ``failed:`` line in two.
    """
    return _CONTROL.sub(lambda m: repr(m.group())[1:-1], str(text))


_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class Command(click.Command):
    """A command whose parser takes a short option (``-c``, ``-o``) straight to
    the short-option matching.

    click first looks every option up as a long one and, for a short one,
    builds a "no such option" error with spelling suggestions (importing
    difflib and the message catalogues, milliseconds of every run) before
    matching it as a short option. The result is the same either way.
    """

    def make_parser(self, ctx: click.Context) -> Any:
        parser = super().make_parser(ctx)
        short = getattr(parser, "_short_opt", None)
        long = getattr(parser, "_long_opt", None)
        match_long = getattr(parser, "_match_long_opt", None)
        match_short = getattr(parser, "_match_short_opt", None)
        if not (isinstance(short, dict) and isinstance(long, dict) and callable(match_long)
                and callable(match_short)):
            return parser  # another click: its own matching

        def match(opt: str, explicit_value: str | None, state: Any) -> None:
            if opt in short and opt not in long:
                match_short(opt if explicit_value is None else f"{opt}={explicit_value}", state)
            else:
                match_long(opt, explicit_value, state)

        parser._match_long_opt = match
        return parser

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        rest = super().parse_args(ctx, args)
        for param in self.params:
            if param.name not in PATH_PARAMS:
                continue
            value = ctx.params.get(param.name)
            if value == "" or (isinstance(value, tuple) and "" in value):
                # -o "" wrote to stdout, a report or summary named a folder, compare failed
                # with "cannot access" (an unset shell variable, -o "$OUT", most likely)
                raise click.BadParameter("an empty name", ctx=ctx, param=param)
        return rest


#: The parameters that name a file or a folder (an empty name is a usage error).
PATH_PARAMS = frozenset({"trajectory", "path", "reference", "result", "results",
                         "constraints_path", "config_path", "output", "output_dir",
                         "report_path", "summary_path", "input_dir", "folder"})


def fail(message: str) -> click.ClickException:
    """A one-line ``Error: ...`` with exit status 1."""
    text = one_line(message)
    if len(text) > MESSAGE_LIMIT:  # a last guard; values are cut by laptraj.errors.excerpt
        text = text[:MESSAGE_LIMIT - 20] + " ... " + text[-15:]
    return click.ClickException(text)


#: Parameters that library messages name in backticks (`vmax`, `boundary: rest`)
#: and the command line sets with an option: on the command line, the option.
OPTION_NAMED = {"retime": ("vmax", "amax", "wmax", "alphamax", "duration", "dt", "boundary")}

_BACKTICKED = re.compile(r"`([a-z_]+)(?:: ([a-z_]+))?`")

_OPTIONS_KEY = "laptraj.options"


def name_options(config: dict[str, Any] | None, overrides: dict[str, dict[str, Any]],
                 flags: dict[str, str] | None = None) -> None:
    """Let errors of this command name the options the user types, not the parameters.

    A parameter of :data:`OPTION_NAMED` is named by its option (``--vmax``)
    unless the pipeline file ``config`` sets it and no option overrides it
    (then the file's key stays). ``flags`` maps a parameter to the command's
    own option where it differs from the stage's.
    """
    from laptraj.stages import STAGES

    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return
    names: dict[str, str] = {}
    for stage, params in OPTION_NAMED.items():
        in_file = (config or {}).get(stage)
        typed = overrides.get(stage, {})
        for name in params:
            if isinstance(in_file, dict) and name in in_file and name not in typed:
                continue
            flag = (flags or {}).get(name) or STAGES[stage].param(name).flag
            if flag:
                names[name] = flag
    ctx.meta[_OPTIONS_KEY] = names


def as_typed(message: str) -> str:
    """``message`` with the parameters :func:`name_options` chose named by their option."""
    ctx = click.get_current_context(silent=True)
    names = ctx.meta.get(_OPTIONS_KEY) if ctx is not None else None
    if not names:
        return message

    def option(match: re.Match) -> str:
        flag = names.get(match.group(1))
        if flag is None:
            return match.group()
        return f"`{flag} {match.group(2)}`" if match.group(2) else f"`{flag}`"

    return _BACKTICKED.sub(option, message)


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn library errors and OS errors into one ``Error:`` line; warnings to stderr."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        except LaptrajError as exc:
            raise fail(as_typed(str(exc))) from None
        except OSError as exc:
            name = f" {exc.filename!r}" if getattr(exc, "filename", None) else ""
            raise fail(f"cannot access{name}: {exc.strerror or exc}") from None
        finally:
            # Only laptraj's own warnings: numpy's floating-point warnings and
            # other libraries' deprecations are not the user's business.
            for w in caught:
                if issubclass(w.category, LaptrajWarning):
                    click.echo(f"Warning: {warning_text(w.message)}", err=True)


def command_errors(func: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator form of :func:`reported_errors`."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with reported_errors():
            return func(*args, **kwargs)

    return wrapper


def source_name(path: str) -> str:
    """How a path is named in messages."""
    return "<stdin>" if path == STDIO else path


def check_named_scale(path: str, points, done: str, doing: str) -> None:
    """:func:`laptraj._validate.check_scale` with the error naming the file ``path``."""
    from laptraj._validate import check_scale

    try:
        check_scale(points, done, doing)
    except InputError as exc:
        raise InputError(f"{source_name(path)}: {exc}") from None


@contextlib.contextmanager
def open_text(path: str) -> Iterator[IO[str]]:
    """Open a UTF-8 text input; ``-`` is stdin. Read within :mod:`laptraj.io.bounded`'s caps."""
    from laptraj.io.bounded import read_text_bounded

    if path == STDIO:
        yield io.StringIO(read_text_bounded(sys.stdin.buffer, "<stdin>"), newline="")
        return
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, expected a file")
    with open(path, "rb") as raw:
        yield io.StringIO(read_text_bounded(raw, path), newline="")


def read_text(path: str) -> str:
    """The whole text of an input file (``-`` is stdin)."""
    try:
        with open_text(path) as stream:
            return stream.read()
    except UnicodeDecodeError:
        raise InputError(f"{source_name(path)}: not UTF-8 text") from None


def check_inputs(*inputs: str | None) -> None:
    """Refuse more than one input read from stdin."""
    if sum(1 for path in inputs if path == STDIO) > 1:
        raise click.UsageError("only one input can be read from stdin ('-')")


def check_not_same(output: str | None, *inputs: str | None) -> None:
    """Refuse an output path that is one of the inputs, or a folder."""
    check_inputs(*inputs)
    if not output or output == STDIO:
        return
    if os.path.isdir(output):
        raise InputError(f"{output}: is a folder; give a file name for the output")
    out = os.path.realpath(output)
    for path in inputs:
        if path and path != STDIO and os.path.realpath(path) == out:
            raise InputError(f"{output}: the output would overwrite the input; "
                             "choose another output path")


def emit(output: str | None, write: Callable[[IO[Any]], None], *, binary: bool = False) -> None:
    """Write a result whole to ``output`` (see :mod:`laptraj.io.atomic`), or stdout for ``-``."""
    from laptraj.io.atomic import write_atomic, write_stdout

    if not output or output == STDIO:
        write_stdout(write, binary=binary)
    else:
        write_atomic(output, write, binary=binary)


def report_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """Add ``--report FILE`` and ``-v/--verbose`` (see :func:`reports_around`)."""
    func = click.option("-v", "--verbose", is_flag=True,
                        help="Print one line per stage on stderr: its time and figures.")(func)
    return click.option("--report", "report_path", metavar="FILE",
                        help="Write what every stage did (figures, time, warnings) as JSON "
                             "to FILE ('-': stderr); nothing is written on error.")(func)


def check_report_path(report_path: str | None, *inputs: str | None) -> None:
    """Refuse a report path that is an input, a folder, or in a missing folder."""
    if report_path in (None, STDIO):
        return
    check_not_same(report_path, *inputs)
    folder = os.path.dirname(os.path.abspath(report_path))
    if not os.path.isdir(folder):
        raise InputError(f"{report_path}: the folder {folder} does not exist")


@contextlib.contextmanager
def reports_around(report_path: str | None, verbose: bool, reports,
                   **extra: Any) -> Iterator[None]:
    """Write the JSON report around the body (which writes the result), all or nothing.

    The report is written first, to its temporary file (a device such as
    ``/dev/full`` straight through), so a report that cannot be written
    stops the command before the result is; it is put in place only when the
    body succeeded. The ``verbose`` summary lines and a report to stderr
    (``-``) follow the body.
    """
    from laptraj.io.atomic import written_before
    from laptraj.report import reports_json

    text = reports_json(reports, **extra) if report_path is not None else ""
    if report_path is None or report_path == STDIO:
        yield
    else:
        with written_before(report_path, lambda stream: stream.write(text)):
            yield
    if verbose:
        for report in reports:
            click.echo(report.summary(), err=True)
    if report_path == STDIO:
        click.echo(text, err=True, nl=False)


def pose_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--orientation`` and ``--normalize`` options of commands reading poses."""
    func = click.option(
        "--normalize", is_flag=True,
        help="Accept quaternions that are not unit (within 1e-6) and normalise them.")(func)
    return click.option(
        "--orientation", metavar="COLS",
        help="The four quaternion columns, x,y,z,w (scalar last) or w,x,y,z when the "
             "first name ends in 'w' (e.g. quat_w,quat_x,quat_y,quat_z); default: "
             "qx,qy,qz,qw if present; 'none': every column is a position.")(func)


def format_value(value: Any) -> str:
    """A metric value for a human-readable table."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def hold_value(ctx: click.Context, param: click.Parameter, value: str | None):
    """``--hold-until 420`` (a sample) or ``--hold-until 4.2`` (a time, seconds)."""
    if value is None:
        return None
    text = value.strip()
    if re.fullmatch(r"[+-]?[0-9]{1,18}", text):
        return ("index", int(text), "--hold-until")
    number = r"[+-]?([0-9]+\.[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|[+-]?[0-9]+[eE][+-]?[0-9]+"
    if re.fullmatch(number, text) and math.isfinite(float(text)):
        return ("time", float(text), "--hold-until")
    raise click.BadParameter(f"expected a sample index (420) or a time (4.2), got {value!r}")


def hold_option(func):
    """Add ``--hold-until INDEX|T``."""
    return click.option(
        "--hold-until", "hold", metavar="INDEX|T", callback=hold_value,
        help="Samples up to INDEX (a whole number) or up to time T (a number with a point "
             "or an exponent, seconds) were executed: keep them, and the two after, exactly as "
             "recorded (see 'hold' in the constraints file).")(func)

"""``laptraj replan``: re-edit a trajectory for every target update read on stdin."""

from __future__ import annotations

import os
import sys
from typing import Any

import click

from laptraj.errors import ConstraintError, InputError, LaptrajError
from laptraj.io.atomic import stdout_closed, write_whole
from laptraj.io.registry import Output

from .common import Command, command_errors, fail, source_name
from .ioopts import load_loaded, load_pipeline, write_output
from .stageopts import config_option, stage_options, stage_overrides, stages_option

#: Constraint kinds a replanning session takes.
REPLAN_KINDS = frozenset({"position", "hold"})


@click.command(cls=Command)
@click.argument("trajectory", metavar="TRAJECTORY")
@click.option("-c", "--constraints", "constraints_path", metavar="FILE", required=True,
              help="Constraints file: the constrained samples and their first targets "
                   "(position constraints, and optionally a hold).")
@click.option("-o", "--output", "output_dir", metavar="DIR",
              help="Write each plan to DIR/plan-LINE.<format> (LINE: the update's line "
                   "number, six digits) and print {\"line\", \"file\"} on stdout instead "
                   "of the plan.")
@click.option("--output-format", "out_fmt", metavar="NAME",
              help="Format of the plan files with -o (default: the input's).")
@config_option
@stages_option
@stage_options
@command_errors
def replan(trajectory: str, constraints_path: str, output_dir: str | None, out_fmt: str | None,
           config_path: str | None, stages: str | None, **kwargs: Any) -> None:
    """Re-edit TRAJECTORY for every target update read from stdin, one JSON line each.

    Set-up (reading, the pipeline, the Laplacian system) happens once; every
    update reuses it, and ARAP starts from the previous plan. An update is a
    JSON object such as

        {"targets": {"-1": [0.4, 0.2]}, "hold_until": 420}

    "targets" maps constrained samples (index as text; negative counts from
    the end) to new positions, the others keep theirs; "hold_until" (or
    "hold_until_time") is the last executed sample, kept as recorded from
    then on (null lifts it). Each plan goes to stdout as one JSON line
    {"line", "hold_until", "columns", "t" (with a time column), "points"}.
    A malformed update gives one Error line on stderr naming its line
    number and is skipped; the end of input ends the session (exit 0).
    Stages: align, laplace and arap (default: all three).
    """
    from laptraj.replan import Session

    if sys.stdin is None:
        raise InputError("<stdin>: standard input is closed; replan reads its updates there")
    if output_dir is None and stdout_closed():
        raise InputError("<stdout>: standard output is closed; give a folder with -o")
    if trajectory == "-":
        raise click.BadParameter("stdin carries the updates; give the trajectory as a file",
                                 param_hint="TRAJECTORY")
    pipeline = load_pipeline(config_path, stages, stage_overrides(kwargs))
    _check_stages(pipeline.names, stages, config_path)
    loaded, resolved = load_loaded(trajectory, constraints_path, None)
    cname = source_name(constraints_path)
    extra = sorted(resolved.kinds - REPLAN_KINDS)
    if extra:
        raise ConstraintError(f"{cname}: replan takes position constraints and a hold, "
                              f"not {extra[0]} constraints")
    traj = loaded.trajectory
    hold = resolved.extra.get("hold")
    free = resolved.indices > hold.pinned if hold is not None else resolved.indices >= 0
    if not free.any():
        raise ConstraintError(f"{cname}: no constrained sample outside the hold to move")
    if output_dir is not None and not os.path.isdir(output_dir):
        what = ("is not a folder" if os.path.exists(output_dir)
                else "no such folder (create it first)")
        raise InputError(f"{output_dir}: {what}")
    try:
        session = Session(traj.points, resolved.indices[free], resolved.targets[free],
                          stages=pipeline.names,
                          params={s.name: dict(p) for s, p in pipeline.steps},
                          times=traj.times, hold_until=None if hold is None else hold.until)
    except LaptrajError as exc:
        raise fail(f"{cname}: {exc}") from None
    _serve(session, traj, loaded, output_dir, out_fmt)


def _check_stages(names, stages: str | None, config_path: str | None) -> None:
    """replan runs align, laplace and arap (the Editor's stages), laplace among them; the
    error names where the list came from (``--stages`` is a usage error)."""
    from laptraj.editor import EDITOR_STAGES

    other = [name for name in names if name not in EDITOR_STAGES]
    problem = (f"replan runs the stages {', '.join(EDITOR_STAGES)}; got {other[0]!r}"
               + (" (retime a plan with laptraj retime)" if other[0] == "retime" else "")
               if other else None if "laplace" in names else "replan needs the laplace stage")
    if problem is None:
        return
    if stages is not None:
        raise click.BadParameter(problem, param_hint="'--stages'")
    raise InputError(f"{source_name(config_path or 'pipeline')}: {problem}")


def _serve(session, traj, loaded, output_dir: str | None, out_fmt: str | None) -> None:
    from laptraj.io.memory import release_freed_memory
    from laptraj.replan import parse_update, plan_bytes

    columns = traj.coordinate_columns
    # An update's temporaries (a plan line's few hundred kB) then stay on the C heap
    # for the next one: glibc's default would hand them back and fault them in anew.
    release_freed_memory()
    sys.stdout.flush()
    out = getattr(sys.stdout, "buffer", None)  # plans go out as bytes (ASCII)
    for number, line in enumerate(_lines(), start=1):
        if line is None:
            click.echo(f"Error: <stdin>:{number}: {_too_long()}; the update is skipped", err=True)
            continue
        if not line.strip():
            continue
        try:
            plan = session.update(parse_update(line), commit=False)
            if output_dir is None:
                text = plan_bytes(number, plan, columns, session.pending_hold, traj.times,
                                  end=b"\n")
            else:
                path = _write_plan(output_dir, number, plan, traj, loaded, out_fmt)
                text = f'{{"line":{number},"file":{_json_string(path)}}}\n'.encode()
        except LaptrajError as exc:
            click.echo(f"Error: {fail(f'<stdin>:{number}: {exc}').message}", err=True)
            continue
        except (ArithmeticError, ValueError) as exc:  # numbers beyond what the solve represents
            message = f"<stdin>:{number}: cannot solve this update: {exc}"
            click.echo(f"Error: {fail(message).message}", err=True)
            continue
        try:
            if out is not None:
                write_whole(out, text)
            else:
                sys.stdout.write(text.decode("ascii"))
                sys.stdout.flush()
        except OSError as exc:
            raise fail(f"<stdout>: cannot write: {exc.strerror or exc}") from None
        session.commit()  # delivered: a later hold keeps this plan's samples


def _lines():
    """The lines of stdin, decoded; ``None`` for a line longer than the line cap.

    A line is read at most to the cap (``laptraj --max-input-size``), and the
    rest of a longer one is skipped in chunks, so an endless line costs bounded
    memory and the session goes on with the next line.
    """
    from laptraj.io.bounded import CHUNK, limits

    stream = sys.stdin.buffer
    cap = limits.max_line
    while raw := stream.readline(cap + 1):
        if len(raw) > cap and not raw.endswith(b"\n"):
            while raw and not raw.endswith(b"\n"):
                raw = stream.readline(CHUNK)
            yield None
        else:
            yield raw.decode("utf-8", errors="replace")


def _too_long() -> str:
    from laptraj.io.bounded import limits

    return (f"a line longer than {limits.max_line} bytes, the limit for text inputs "
            "(raise it with laptraj --max-input-size SIZE)")


def _write_plan(output_dir: str, number: int, plan, traj, loaded, out_fmt: str | None) -> str:
    from laptraj.io import registry

    fmt = registry.output_format(None, out_fmt, loaded.format)
    suffix = fmt.suffixes[0] if fmt.suffixes else f".{fmt.name}"
    path = os.path.join(output_dir, f"plan-{number:06d}{suffix}")
    write_output(path, Output.of_trajectory(traj.with_points(plan), loaded.context),
                 fmt.name, loaded.format, None)
    return path


def _json_string(text: str) -> str:
    import json

    return json.dumps(text)

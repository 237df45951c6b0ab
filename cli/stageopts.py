"""Command-line flags generated from the stage registry.

Each stage parameter that declares a ``flag`` becomes an option; its value
is ``None`` unless given, so the pipeline file's value (or the default)
stands unless the flag overrides it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from laptraj.errors import InputError
from laptraj.pipeline import parse_stage_list
from laptraj.stages import DEFAULT_STAGES, STAGES, Param


def _dest(stage: str, param: str) -> str:
    return f"stage__{stage}__{param.replace('-', '_')}"


class FloatList(click.ParamType):
    """One number or a comma-separated list of numbers."""

    name = "N[,N...]"

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        if isinstance(value, (list, tuple)):
            return list(value)
        try:
            return [float(v) for v in str(value).split(",")]
        except ValueError:
            self.fail(f"expected a number or comma-separated numbers, got {value!r}", param, ctx)


def _option(stage_name: str, p: Param) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    assert p.flag is not None
    help_text = f"[{stage_name}] {p.help}"
    if p.kind is bool:
        if "/" in p.flag:
            return click.option(p.flag, _dest(stage_name, p.name), default=None, help=help_text)
        return click.option(p.flag, _dest(stage_name, p.name), is_flag=True, flag_value=True,
                            default=None, help=help_text)
    if p.kind == "floats":
        kind: Any = FloatList()
    elif p.choices:
        kind = click.Choice(p.choices)
    elif p.kind is int:
        kind = click.INT
    elif p.kind is float:
        kind = click.FLOAT
    else:
        kind = click.STRING
    default = "" if p.default is None else f" (default: {p.default})"
    return click.option(p.flag, _dest(stage_name, p.name), type=kind, default=None,
                        help=help_text + default, callback=_validator(p))


def param_callback(stage: str, name: str) -> Callable[[Any, Any, Any], Any]:
    """A click callback checking a value as the stage's parameter ``name`` would."""
    return _validator(STAGES[stage].param(name))


def _validator(p: Param) -> Callable[[Any, Any, Any], Any]:
    """A click callback applying the parameter's own checks (bad values exit 2)."""

    def check(ctx: Any, param: Any, value: Any) -> Any:
        if value is None:
            return None
        try:
            p.validate(value, "value")
        except InputError as exc:
            raise click.BadParameter(str(exc).removeprefix("value: ")) from None
        return value

    return check


def stage_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """Add one option per flagged stage parameter of every registered stage."""
    for name in sorted(STAGES, reverse=True):
        for p in reversed(STAGES[name].params):
            if p.flag:
                func = _option(name, p)(func)
    return func


def stage_overrides(kwargs: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Pop the generated options out of ``kwargs`` as ``{stage: {param: value}}``."""
    out: dict[str, dict[str, Any]] = {}
    for key in [k for k in kwargs if k.startswith("stage__")]:
        value = kwargs.pop(key)
        if value is None:
            continue
        _, stage, param = key.split("__", 2)
        out.setdefault(stage, {})[param] = value
    return out


def check_stages(value: str | None) -> str | None:
    """Validate ``--stages`` as a usage error (exit 2)."""
    if value is None:
        return None
    names = parse_stage_list(value)
    if not names:
        raise click.BadParameter("expected stage names separated by commas",
                                 param_hint="'--stages'")
    for name in names:
        if name not in STAGES:
            raise click.BadParameter(
                f"unknown stage {name!r} (available: {', '.join(sorted(STAGES))})",
                param_hint="'--stages'",
            )
        if names.count(name) > 1:
            raise click.BadParameter(f"stage {name!r} is listed more than once",
                                     param_hint="'--stages'")
    if "retime" in names and names[-1] != "retime":
        raise click.BadParameter("'retime' must be the last stage", param_hint="'--stages'")
    return value


def config_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--config FILE`` option (a pipeline file), passed as ``config_path``."""
    return click.option("--config", "config_path", metavar="FILE",
                        help="Pipeline file (YAML): stages and their parameters.")(func)


def stages_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--stages LIST`` option; a bad list is a usage error (exit 2, :func:`check_stages`)."""
    return click.option(
        "--stages", metavar="LIST", callback=lambda ctx, param, value: check_stages(value),
        help=f"Comma-separated stages to run, in order (default: {','.join(DEFAULT_STAGES)}; "
             f"available: {', '.join(sorted(STAGES))}).")(func)


def _setting(stage: str, p: Param, value: Any, flag: str | None) -> str:
    """How a user sets parameter ``p`` to ``value``: its flag, or the config key."""
    if flag is None:
        return f"{stage}.{p.name}: {value}"
    if p.kind is bool:
        on, _, off = flag.partition("/")
        return on if value else off or f"{stage}.{p.name}: false"
    return f"{flag} {value}"


def check_effective(pipeline: Any, overrides: dict[str, dict[str, Any]],
                    flags: dict[str, str] | None = None) -> None:
    """A flag that has no effect in the chosen mode is a usage error naming what it needs.

    ``flags`` maps a parameter name to the flag that sets it where the command's
    flag differs from ``laptraj edit``'s (``retime --method`` for ``--retime``).
    """
    from laptraj.pipeline import inert_overrides

    flags = flags or {}
    for stage, param, needed, values in inert_overrides(pipeline, overrides):
        flag = flags.get(needed.name, needed.flag)
        given = flags.get(param.name, param.flag)
        if needed.kind is bool and values == (False,) and flag and "/" not in flag:
            raise click.UsageError(f"{given} has no effect with {flag}")  # --dt, --at-knots
        ways = " or ".join(_setting(stage.name, needed, v, flag) for v in values)
        raise click.UsageError(f"{given} has no effect without {ways}")

"""The ``laptraj`` command group.

Commands are imported only when they run, so ``laptraj edit`` never pays
for the imports of ``plot`` (matplotlib), ``retime`` (toppra) or ``batch``
(dask).
"""

from __future__ import annotations

import importlib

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


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="laptraj")
def cli() -> None:
    """Edit recorded robot trajectories while keeping their shape.

    Move chosen samples of a trajectory (new start, new goal, a via point)
    and let the rest follow: similarity alignment, Laplacian editing, and
    post-processing stages, from files or shell pipelines. Data goes to
    stdout only; messages go to stderr. Exit status: 0 success, 1 bad input
    or failed solve, 2 usage error (batch: 3 when some files failed).
    """


def main() -> None:  # pragma: no cover - console entry point
    cli()


if __name__ == "__main__":  # pragma: no cover
    main()

"""The ``laptraj`` command group."""

from __future__ import annotations

import click

from laptraj import __version__

from .edit import edit


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="laptraj")
def cli() -> None:
    """Edit recorded robot trajectories while keeping their shape.

    Move chosen samples of a trajectory (new start, new goal, a via point)
    and let the rest follow: similarity alignment, Laplacian editing, and
    post-processing stages, from files or shell pipelines. Data goes to
    stdout only; messages go to stderr. Exit status: 0 success, 1 bad input
    or failed solve, 2 usage error.
    """


cli.add_command(edit)


def main() -> None:  # pragma: no cover - console entry point
    cli()


if __name__ == "__main__":  # pragma: no cover
    main()

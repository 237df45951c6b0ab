"""Trajectory input and output options shared by the commands, and reading/writing them."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
from collections.abc import Callable, Iterator
from typing import IO, Any

import click

from laptraj.errors import InputError
from laptraj.io import registry
from laptraj.io.registry import Loaded, Output, ReadOptions

from .common import STDIO, emit, source_name


def _format_list() -> str:
    return "; ".join(f"{f.name}: {f.description}" for f in registry.FORMATS.values())


def _columns(ctx: click.Context, param: click.Parameter, value: str | None):
    if value is None:
        return None
    names = tuple(v.strip() for v in value.split(","))
    if not all(names):
        raise click.BadParameter("expected column names separated by commas")
    if len(set(names)) != len(names):
        raise click.BadParameter("a column is named twice")
    return names


def input_format_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--format``, ``--output-format``, ``--topic`` and ``--columns``."""
    choice = click.Choice(registry.names())
    options = [
        click.option("--format", "fmt", type=choice,
                     help="Input format (default: from the content and the extension; "
                          f"CSV for unrecognised stdin). Formats: {_format_list()}."),
        click.option("--output-format", "out_fmt", type=choice,
                     help="Output format (default: from the output's extension, else the "
                          "input's)."),
        click.option("--topic", metavar="TOPIC",
                     help="Bag topic to read (default: the bag's only trajectory topic)."),
        click.option("--columns", "columns", metavar="LIST", callback=_columns,
                     help="Comma-separated column names: for .npy the names of the array's "
                          "columns (default x0, x1, ...); for Parquet the columns to edit "
                          "(the others are carried through unchanged)."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


@contextlib.contextmanager
def open_input(path: str) -> Iterator[IO[bytes]]:
    """Open a trajectory input as a binary stream; ``-`` is stdin."""
    if path == STDIO:
        yield sys.stdin.buffer
        return
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, expected a file")
    with open(path, "rb") as stream:
        yield stream


def read_input(path: str, fmt: str | None, topic: str | None = None,
               columns: tuple[str, ...] | None = None, orientation: Any = None,
               normalize: bool = False) -> Loaded:
    """Read a trajectory file in any registered format (detected unless ``fmt`` is given)."""
    options = ReadOptions(path=None if path == STDIO else path, topic=topic, columns=columns,
                          orientation=orientation, normalize=normalize)
    source = source_name(path)
    folder = registry.folder_format(path) if path != STDIO else None
    if folder is not None and fmt in (None, folder.name):
        return folder.read(None, source, options)  # type: ignore[arg-type]
    with open_input(path) as stream:
        return registry.load(stream, source, fmt, options)


def write_output(output: str | None, result: Output, fmt: str | None, input_format: str,
                 precision: int | None) -> None:
    """Write a result in the format ``fmt``, else the output's suffix's, else the input's."""
    chosen = registry.output_format(output, fmt, input_format)
    if chosen.name != input_format:
        result = dataclasses.replace(result, context=None)
    if chosen.binary and (not output or output == STDIO) and sys.stdout.isatty():
        raise InputError(f"the {chosen.name} format is binary: give an output file (-o FILE)")
    chosen.load_module()
    emit(output, lambda stream: chosen.write(stream, result, precision), binary=True)

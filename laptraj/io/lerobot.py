"""LeRobot v3 datasets: the folder layout, its episodes, and writing a data file back.

A LeRobot v3 dataset is a folder with ``meta/info.json`` (``codebase_version``
``v3.*``, ``total_episodes``) and its frames in ``data/chunk-*/file-*.parquet``:
one row per frame, several episodes per file, each episode a run of
consecutive rows with one ``episode_index``, ``timestamp`` its time.
Everything else (``meta/``, ``videos/``, ...) is left as it is.

:func:`open_dataset` checks the layout (in the parent process, before any
work); :func:`episode_rows` splits a data file's table into its episodes;
:func:`write_like` writes an edited table with the input file's row groups
and compression. pyarrow is imported only inside the functions that need it.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import re
from typing import Any

from laptraj.errors import InputError

#: The dataset's description, relative to its folder.
INFO = os.path.join("meta", "info.json")
#: Data files, relative to the dataset folder.
DATA_GLOB = os.path.join("data", "chunk-*", "file-*.parquet")
#: The columns every data file has: the episode of a row and its time.
EPISODE, TIME = "episode_index", "timestamp"
#: Stem of an episode's own constraints file (``episode_000003.constraints.yaml``).
EPISODE_STEM = "episode_{:06d}"
_DATA_NAME = re.compile(r"^data/chunk-[^/]*/file-[^/]*\.parquet$")


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A checked LeRobot v3 dataset folder.

    Attributes
    ----------
    root : str
        The folder, as given.
    total_episodes : int
        ``total_episodes`` of ``meta/info.json``; episodes are ``0 .. total_episodes-1``.
    data_files : tuple of str
        The data files, ``/``-separated paths relative to ``root``, sorted.
    """

    root: str
    total_episodes: int
    data_files: tuple[str, ...]

    def path(self, rel: str) -> str:
        """The path of a file of the dataset, as messages name it."""
        return os.path.join(self.root, *rel.split("/"))


def looks_like_dataset(folder: str) -> bool:
    """Whether ``folder`` has a LeRobot layout: ``meta/info.json`` or data chunk files."""
    return os.path.isfile(os.path.join(folder, INFO)) or \
        bool(glob.glob(os.path.join(glob.escape(folder), DATA_GLOB)))


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def open_dataset(folder: str) -> Dataset:
    """Check a LeRobot v3 dataset folder and list its data files.

    Raises
    ------
    InputError
        ``meta/info.json`` missing, unreadable or not a v3 description, no
        data file; the message names the file (and the line of bad JSON).
    """
    info_path = os.path.join(folder, INFO)
    if not os.path.isfile(info_path):
        raise InputError(f"{info_path}: missing: a LeRobot dataset describes itself in "
                         "meta/info.json")
    try:
        with open(info_path, "rb") as stream:
            raw = stream.read(1 << 24)
        text = raw.decode("utf-8")
        info = json.loads(text)
    except UnicodeDecodeError:
        raise InputError(f"{info_path}: not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{info_path}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except OSError as exc:
        raise InputError(f"{info_path}: cannot read it: {exc.strerror or exc}") from None
    if not isinstance(info, dict):
        raise InputError(f"{info_path}: expected a JSON object, got {type(info).__name__}")
    version = info.get("codebase_version")
    if not isinstance(version, str) or not version.startswith("v3"):
        raise InputError(f"{info_path}: codebase_version is {version!r}: only LeRobot v3 "
                         "datasets (v3.x) are supported")
    total = info.get("total_episodes")
    if isinstance(total, bool) or not isinstance(total, int) or total < 0:
        raise InputError(f"{info_path}: total_episodes must be a whole number >= 0, "
                         f"got {total!r}")
    found = sorted(os.path.relpath(p, folder).replace(os.sep, "/")
                   for p in glob.glob(os.path.join(glob.escape(folder), DATA_GLOB)))
    files = tuple(p for p in found if _DATA_NAME.match(p))
    if not files:
        raise InputError(f"{os.path.join(folder, 'data')}: no data files "
                         "(data/chunk-*/file-*.parquet) in the dataset")
    return Dataset(folder, total, files)


def episode_rows(table: Any, source: str, total_episodes: int) -> list[tuple[int, int, int]]:
    """The episodes of a data file's table: ``(episode, first row, row after the last)``.

    Raises
    ------
    InputError
        No ``episode_index`` or ``timestamp`` column, an episode index that is
        not a whole number, null, outside ``0 .. total_episodes-1`` or whose
        rows are not consecutive; the message names the file and the row.
    """
    import numpy as np
    import pyarrow as pa

    names = table.schema.names
    for needed in (EPISODE, TIME):
        if needed not in names:
            raise InputError(f"{source}: no column {needed!r} (a LeRobot data file has "
                             f"{EPISODE!r} and {TIME!r}; columns: {', '.join(names)})")
    column = table.column(EPISODE)
    if not pa.types.is_integer(column.type):
        raise InputError(f"{source}: column {EPISODE!r} is {column.type}, expected integers")
    if column.null_count:
        row = next(i for i, v in enumerate(column.is_valid().to_pylist()) if not v)
        raise InputError(f"{source}: column {EPISODE!r}: row {row} is empty (null)")
    values = column.to_numpy().astype(np.int64, copy=False)
    if len(values) == 0:
        raise InputError(f"{source}: the file has no rows")
    bad = np.flatnonzero((values < 0) | (values >= total_episodes))
    if len(bad):
        row = int(bad[0])
        raise InputError(f"{source}: row {row}: episode {int(values[row])} is out of range: "
                         f"meta/info.json has total_episodes {total_episodes}")
    starts = np.concatenate([[0], np.flatnonzero(np.diff(values)) + 1])
    stops = np.append(starts[1:], len(values))
    episodes = values[starts]
    seen: dict[int, int] = {}
    for episode, start in zip(episodes.tolist(), starts.tolist(), strict=True):
        if episode in seen:
            raise InputError(f"{source}: row {start}: the rows of episode {episode} are not "
                             f"consecutive (it also starts at row {seen[episode]})")
        seen[episode] = start
    return list(zip(episodes.tolist(), starts.tolist(), stops.tolist(), strict=True))


def row_groups(path: str) -> tuple[list[int], str | None]:
    """The row counts of a Parquet file's row groups and its compression codec."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata
    sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
    codec = None
    if meta.num_row_groups and meta.row_group(0).num_columns:
        codec = meta.row_group(0).column(0).compression
    return sizes, codec


def write_like(table: Any, path: str, sizes: list[int], codec: str | None) -> None:
    """Write ``table`` to ``path`` with the given row-group sizes and compression."""
    import pyarrow.parquet as pq

    names = {"UNCOMPRESSED": "none", "LZ4_RAW": "lz4"}
    compression = names.get(codec.upper(), codec.lower()) if codec else "snappy"
    with pq.ParquetWriter(path, table.schema, compression=compression) as writer:
        at = 0
        for size in sizes or [table.num_rows]:
            writer.write_table(table.slice(at, size), row_group_size=max(1, size))
            at += size

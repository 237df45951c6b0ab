"""The trajectory file formats, one module each, behind one registry.

A :class:`Format` names its module (imported only when the format is used,
so heavy optional libraries never slow down the common path), its file name
suffixes, whether it is binary, the optional extra it needs, and a content
test (``sniff``) on the first bytes of a file. Adding a format is one module
with ``read`` and ``write`` functions and one :func:`register` line below.

Readers take a binary stream (text formats decode inside) and return a
:class:`Loaded`: the trajectory, the name of the format that was detected,
and a ``context`` the writer of the same format uses to write the result
back in the input's shape (a bag's topic and message type, the carried-
through columns of a table, the message kind of a ROS YAML file). Writers
take a binary stream and an :class:`Output`.
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import os
import re
from collections.abc import Callable, Sequence
from typing import IO, Any

import numpy as np

from laptraj._records import record
from laptraj.errors import InputError, MissingDependencyError
from laptraj.trajectory import Trajectory


@record(frozen=True)
class ReadOptions:
    """What a reader may need beyond the bytes.

    Attributes
    ----------
    path : str or None
        The file's path when it is a file (bag readers need one); None for stdin.
    topic : str or None
        The bag topic to read (``--topic``).
    columns : tuple of str or None
        The columns to edit (``--columns``): for NumPy files the names of the
        array's columns, for Parquet the columns chosen among the table's.
    orientation : str, sequence of str, False or None
        The orientation columns (see :func:`laptraj.trajectory.orientation_layout`).
    normalize : bool
        Accept quaternions that are not unit and normalise them.
    """

    path: str | None = None
    topic: str | None = None
    columns: tuple[str, ...] | None = None
    orientation: Any = None
    normalize: bool = False

    @property
    def layout(self) -> dict[str, Any]:
        """The keyword arguments of :meth:`Trajectory.from_table` these options set."""
        return {"orientation": self.orientation, "normalize": self.normalize}


@record(frozen=True, eq=False)
class Loaded:
    """What a reader found: the trajectory, its format and what the writer needs."""

    trajectory: Trajectory
    format: str
    context: Any = None


@record(frozen=True, eq=False)
class Output:
    """What a writer writes.

    Attributes
    ----------
    columns : list of str
        The table's column names, in order (table formats write these).
    table : ndarray, shape (m, len(columns))
    times_key : str or None
        The time column among ``columns`` (always written exactly).
    coordinates : list of str
        The coordinate columns (message formats map these to joints or axes).
    velocities, accelerations : ndarray, shape (m, d) or None
        Derivatives of the coordinates when the result was timed (retimed);
        None otherwise, and message formats then drop any they read.
    context : object
        The reader's context when the output has the input's format, else None.
    exact : tuple of str
        Columns never rounded by ``precision`` (quaternions, which must stay unit).
    """

    columns: list[str]
    table: np.ndarray
    times_key: str | None = None
    coordinates: list[str] = dataclasses.field(default_factory=list)
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    context: Any = None
    exact: tuple[str, ...] = ()

    @property
    def times(self) -> np.ndarray | None:
        """The time column, or None."""
        if self.times_key is None:
            return None
        return self.table[:, self.columns.index(self.times_key)]

    @property
    def positions(self) -> np.ndarray:
        """The coordinate columns, shape (m, d)."""
        return self.table[:, [self.columns.index(c) for c in self.coordinates]]

    @classmethod
    def of_trajectory(cls, trajectory: Trajectory, context: Any = None) -> Output:
        """The output of an (untimed) trajectory, with its columns in file order."""
        return cls(list(trajectory.columns), trajectory.table(), trajectory.time_column,
                   list(trajectory.coordinate_columns), context=context,
                   exact=tuple(trajectory.orientation_columns or ()))

    @classmethod
    def of_table(cls, columns: Sequence[str], table: np.ndarray, times_key: str | None = None,
                 context: Any = None, exact: tuple[str, ...] = ()) -> Output:
        """The output of a plain table (every column but the time is a coordinate)."""
        columns = list(columns)
        return cls(columns, np.asarray(table, dtype=float), times_key,
                   [c for c in columns if c != times_key], context=context, exact=exact)

    @classmethod
    def of_timed(cls, timed: Any, names: Sequence[str], context: Any = None) -> Output:
        """The output of a timed trajectory: ``t``, positions, ``v_*`` and ``a_*`` columns."""
        header, table = timed.columns(list(names))
        return cls(header, table, "t", list(names), np.asarray(timed.velocities),
                   np.asarray(timed.accelerations), context)


Reader = Callable[[IO[bytes], str, ReadOptions], Loaded]
Writer = Callable[[IO[bytes], Output, "int | None"], None]


@record(frozen=True)
class Format:
    """One registered file format.

    Attributes
    ----------
    name : str
        What ``--format`` / ``--output-format`` take.
    module : str
        The module with ``read(stream, source, options)`` and
        ``write(stream, output, precision)``; imported on first use.
    suffixes : tuple of str
        File name endings (lower case) that select the format.
    binary : bool
        Whether the format is binary (it is never written to a terminal).
    description : str
        One line for ``--help`` and the README.
    sniff : callable or None
        ``sniff(head: bytes) -> bool``: whether the first bytes of a file are
        this format; formats sharing a suffix (our YAML and ROS message YAML)
        are told apart this way.
    extra : str or None
        The optional extra the format needs (``laptraj[arrow]``), if any.
    requires : str or None
        The module the extra provides; missing, the format fails with one line
        naming the ``pip install`` to run.
    folder : callable or None
        ``folder(path) -> bool``: whether a folder is an input of this format
        (a rosbag2 bag is a folder); its reader then gets no stream, only
        ``options.path``.
    functions : (str, str)
        Names of the reader and the writer in ``module``.
    path_writer : str or None
        For outputs that are folders or need a path (bags): the name of
        ``write_path(path, output, precision)`` in ``module``, which writes
        the whole output or nothing.
    """

    name: str
    module: str
    suffixes: tuple[str, ...]
    binary: bool
    description: str
    sniff: Callable[[bytes], bool] | None = None
    extra: str | None = None
    requires: str | None = None
    folder: Callable[[str], bool] | None = None
    functions: tuple[str, str] = ("read", "write")
    path_writer: str | None = None

    def load_module(self) -> Any:
        """The format's module, after checking its optional dependency."""
        if self.requires is not None:
            require(self.requires, self.extra or self.requires, f"the {self.name} format")
        return importlib.import_module(self.module)

    def read(self, stream: IO[bytes], source: str, options: ReadOptions | None = None) -> Loaded:
        """Read a trajectory from a binary stream."""
        reader = getattr(self.load_module(), self.functions[0])
        return reader(stream, source, options or ReadOptions())

    def write(self, stream: IO[bytes], output: Output, precision: int | None = None) -> None:
        """Write an output to a binary stream."""
        getattr(self.load_module(), self.functions[1])(stream, output, precision)


def require(module: str, extra: str, what: str) -> None:
    """Raise :class:`MissingDependencyError` unless ``module`` can be imported."""
    import importlib.util

    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise MissingDependencyError(
            f"{what} needs the optional package {module!r}: pip install '{extra}'")


FORMATS: dict[str, Format] = {}


def register(fmt: Format) -> Format:
    """Add a format to the registry (its name must be new)."""
    if fmt.name in FORMATS:
        raise ValueError(f"format {fmt.name!r} is already registered")
    FORMATS[fmt.name] = fmt
    return fmt


def names() -> tuple[str, ...]:
    """Every registered format's name, in registration order."""
    return tuple(FORMATS)


def get(name: str) -> Format:
    """The format called ``name``; InputError listing the choices otherwise."""
    try:
        return FORMATS[name]
    except KeyError:
        raise InputError(f"unknown format {name!r}; expected one of "
                         f"{', '.join(FORMATS)}") from None


def suffixes(formats: Sequence[str] | None = None) -> tuple[str, ...]:
    """The file name endings of the given (default: every) format."""
    chosen = formats if formats is not None else list(FORMATS)
    return tuple(s for name in chosen for s in FORMATS[name].suffixes)


def by_suffix(path: str) -> Format | None:
    """The format whose suffix ends ``path`` (longest suffix first), or None."""
    lower = os.path.basename(path.rstrip("/" + os.sep)).lower()
    best: Format | None = None
    for fmt in FORMATS.values():
        for suffix in fmt.suffixes:
            if lower.endswith(suffix) and (best is None or len(suffix) > len(_match(best, lower))):
                best = fmt
    return best


def _match(fmt: Format, lower: str) -> str:
    return max((s for s in fmt.suffixes if lower.endswith(s)), key=len, default="")


def folder_format(path: str) -> Format | None:
    """The format of a folder input (a rosbag2 bag), or None when ``path`` is no such folder."""
    if not os.path.isdir(path):
        return None
    for fmt in FORMATS.values():
        if fmt.folder is not None and fmt.folder(path):
            return fmt
    return None


def sniff(head: bytes, candidates: Sequence[str] | None = None) -> Format | None:
    """The first of ``candidates`` (default: every format) whose content test accepts ``head``."""
    for name in candidates if candidates is not None else FORMATS:
        fmt = FORMATS[name]
        if fmt.sniff is not None and fmt.sniff(head):
            return fmt
    return None


#: Bytes of a file's start given to the content tests.
SNIFF_BYTES = 4096


def detect(path: str | None, head: bytes, given: str | None = None) -> Format:
    """The format of an input: ``given``, else its content, else its suffix, else CSV.

    Content decides first for the formats that share a suffix or come without
    one: a ``.yaml`` file holding a ROS message is a ROS message, stdin holding
    a NumPy array is NumPy.
    """
    if given:
        return get(given)
    by_name = by_suffix(path) if path else None
    if by_name is not None:
        siblings = [f.name for f in FORMATS.values()
                    if set(f.suffixes) & set(by_name.suffixes) and f.sniff is not None]
        found = sniff(head, siblings)
        return found or by_name
    return sniff(head) or FORMATS["csv"]


def output_format(path: str | None, given: str | None, input_format: str) -> Format:
    """The format of an output: ``given``, else its suffix, else the input's format."""
    if given:
        return get(given)
    if path and path != "-":
        found = by_suffix(path)
        if found is not None:
            if len({f.name for f in FORMATS.values()
                    if set(f.suffixes) & set(found.suffixes)}) > 1 \
                    and input_format in FORMATS \
                    and set(FORMATS[input_format].suffixes) & set(found.suffixes):
                return FORMATS[input_format]  # .yaml in, .yaml out: keep the input's kind
            return found
    return get(input_format)


def read_all(stream: IO[bytes] | IO[str]) -> bytes:
    """The rest of a stream as bytes (text streams are encoded as UTF-8)."""
    data = stream.read()
    if isinstance(data, str):
        return data.encode("utf-8")
    return data


def binary_stream(stream: IO[bytes] | IO[str]) -> IO[bytes]:
    """A binary view of an input stream (text streams are read and encoded)."""
    if isinstance(stream, io.TextIOBase):
        return io.BytesIO(read_all(stream))
    return stream  # type: ignore[return-value]


def load(stream: IO[bytes] | IO[str], source: str, fmt: str | None = None,
         options: ReadOptions | None = None) -> Loaded:
    """Read a trajectory, detecting its format unless ``fmt`` is given.

    Parameters
    ----------
    stream : binary stream (a text stream is accepted and encoded as UTF-8)
    source : str
        How messages name the input (a path, or ``<stdin>``).
    fmt : str or None
        A registered format's name; None detects it from ``options.path``'s
        suffix and the content.
    options : ReadOptions or None
    """
    options = options or ReadOptions()
    binary = binary_stream(stream)
    chosen: Format
    if fmt:
        chosen = get(fmt)
    else:
        head = _peek(binary)
        chosen = detect(options.path or (source if source != "<stdin>" else None), head)
    if not chosen.binary:  # text: read in chunks within the size and line caps
        from laptraj.io.bounded import BoundedReader

        binary = BoundedReader(binary, source)  # type: ignore[assignment]
    elif not _regular(binary):  # stdin, a FIFO, a device: read within the size cap
        from laptraj.io.bounded import read_capped

        binary = io.BytesIO(read_capped(binary, source))
    return chosen.read(binary, source, options)


def _regular(stream: IO[bytes]) -> bool:
    """Whether a stream reads a regular file (or memory): bounded by its size."""
    import stat

    try:
        return stat.S_ISREG(os.fstat(stream.fileno()).st_mode)
    except (AttributeError, OSError, ValueError):  # no descriptor: an in-memory stream
        return True


def _peek(stream: IO[bytes]) -> bytes:
    peek = getattr(stream, "peek", None)
    if peek is not None:
        try:
            return peek(SNIFF_BYTES)[:SNIFF_BYTES]
        except (OSError, ValueError):
            pass
    if stream.seekable():
        at = stream.tell()
        head = stream.read(SNIFF_BYTES)
        stream.seek(at)
        return head
    return b""


def write(stream: IO[bytes] | IO[str], output: Output, fmt: str,
          precision: int | None = None) -> None:
    """Write ``output`` in format ``fmt`` to a binary stream (text streams get text)."""
    chosen = get(fmt)
    if isinstance(stream, io.TextIOBase):
        if chosen.binary:
            raise InputError(f"the {fmt} format is binary: it cannot be written to a text stream")
        buffer = io.BytesIO()
        chosen.write(buffer, output, precision)
        stream.write(buffer.getvalue().decode("utf-8"))
        return
    chosen.write(stream, output, precision)  # type: ignore[arg-type]


# ------------------------------------------------------------- content tests


def _text_start(head: bytes) -> str:
    """The first lines of a text head, without a byte-order mark and comments."""
    text = head.decode("utf-8", errors="replace")
    return text[1:] if text.startswith("\ufeff") else text


_YAML_KEY = re.compile(r"^(?:---\s*)?([A-Za-z_][A-Za-z0-9_]*)\s*:(?:\s|$)", re.MULTILINE)
_ROS_KEYS = {"joint_names", "points", "joint_trajectory", "header",
             "multi_dof_joint_trajectory"}


def _yaml_keys(head: bytes) -> list[str]:
    text = _text_start(head)
    keys: list[str] = []
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if line.startswith(" ") or line.startswith("\t") or line.startswith("-"):
            continue
        match = _YAML_KEY.match(line)
        if match is None:
            return keys
        keys.append(match.group(1))
    return keys


def _is_rosmsg(head: bytes) -> bool:
    keys = _yaml_keys(head)
    return bool(keys) and ("joint_names" in keys or "joint_trajectory" in keys) \
        and set(keys) <= _ROS_KEYS


def _is_yaml(head: bytes) -> bool:
    keys = _yaml_keys(head)
    return bool(keys) and keys[0] in ("columns", "points", "t", "time")


register(Format("csv", "laptraj.io.csvfile", (".csv",), False,
                "comma-separated values with a header row"))
register(Format("yaml", "laptraj.io.yamltraj", (".yaml", ".yml"), False,
                "YAML with columns, points and optional t", sniff=_is_yaml))
register(Format("rosmsg", "laptraj.io.rosmsg", (".yaml", ".yml"), False,
                "trajectory_msgs/JointTrajectory or moveit_msgs/RobotTrajectory as YAML",
                sniff=_is_rosmsg))
register(Format("npy", "laptraj.io.numpyfile", (".npy",), True,
                "a NumPy (n, d) float array", sniff=lambda h: h.startswith(b"\x93NUMPY"),
                functions=("read", "write_npy")))
register(Format("npz", "laptraj.io.numpyfile", (".npz",), True,
                "a NumPy archive: one array per column, or points (+ columns, t)",
                sniff=lambda h: h.startswith(b"PK\x03\x04"), functions=("read", "write_npz")))
register(Format("parquet", "laptraj.io.parquetfile", (".parquet",), True,
                "an Apache Parquet table (scalar and fixed-size list columns)",
                sniff=lambda h: h.startswith(b"PAR1"), extra="laptraj[arrow]",
                requires="pyarrow"))


def _is_bag_folder(path: str) -> bool:
    return os.path.isfile(os.path.join(path, "metadata.yaml"))


register(Format("rosbag", "laptraj.io.rosbag", (".bag", ".mcap", ".db3"), True,
                "a rosbag2 (SQLite3 or MCAP) or ROS 1 bag: one topic (--topic)",
                sniff=lambda h: h.startswith((b"#ROSBAG V2.0", b"\x89MCAP0\r\n",
                                              b"SQLite format 3\x00")),
                extra="laptraj[ros]", requires="rosbags", folder=_is_bag_folder,
                path_writer="write_path"))

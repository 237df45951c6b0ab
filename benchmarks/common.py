"""Shared pieces of the benchmark: timing, memory, errors, the result model.

Every timed figure is the median of several repetitions (after one untimed
warm-up call), with the quartiles and the extremes kept beside it; the
number of repetitions adapts to a time budget per figure but never drops
below ``min_repeats``. The garbage collector is off while a repetition runs
(as :mod:`timeit` does).
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import platform
import sys
import time
import tracemalloc
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class Timing:
    """Wall-clock times of repeated calls, in seconds."""

    median: float
    q1: float
    q3: float
    min: float
    max: float
    repeats: int

    @classmethod
    def of(cls, samples: Sequence[float]) -> Timing:
        """Summarize raw per-repetition times."""
        values = np.asarray(samples, dtype=float)
        q1, median, q3 = np.percentile(values, [25, 50, 75])
        return cls(float(median), float(q1), float(q3), float(values.min()),
                   float(values.max()), int(values.size))

    def as_dict(self) -> dict[str, float | int]:
        return dataclasses.asdict(self)


def time_call(
    fn: Callable[[], Any],
    *,
    budget: float = 1.0,
    min_repeats: int = 3,
    max_repeats: int = 50,
    warmup: bool = True,
    cap: float | None = None,
) -> Timing:
    """Time ``fn()``: median of repetitions fitting in about ``budget`` seconds.

    Parameters
    ----------
    fn : callable
        Called without arguments; its result is discarded.
    budget : float
        Seconds to spend on the timed repetitions (roughly).
    min_repeats, max_repeats : int
        Bounds on the number of timed repetitions.
    warmup : bool
        Make one untimed call first (imports, caches, page faults).
    cap : float, optional
        For slow calls: fewer than ``min_repeats`` repetitions (at least one)
        when they would take more than ``cap`` seconds in all.
    """
    estimate = None
    if warmup:
        start = time.perf_counter()
        fn()
        estimate = time.perf_counter() - start
    samples = [_timed(fn)]
    estimate = min(samples[0], estimate) if estimate is not None else samples[0]
    repeats = min_repeats if estimate <= 0 else math.ceil(budget / estimate)
    repeats = max(min_repeats, min(max_repeats, repeats))
    if cap is not None and estimate > 0:
        repeats = min(repeats, max(1, math.floor(cap / estimate)))
    while len(samples) < repeats:
        samples.append(_timed(fn))
    return Timing.of(samples)


def time_group(
    fns: dict[str, Callable[[], Any]],
    *,
    budget: float = 1.0,
    min_repeats: int = 3,
    max_repeats: int = 50,
    warmup: bool = True,
) -> dict[str, Timing]:
    """Time several functions with interleaved repetitions (round robin).

    On a shared, noisy machine, interleaving spreads any slow period over
    all of them, so their ratios stay fair. Every function gets the same
    number of repetitions, chosen so that one round of all of them times the
    repetitions fits in about ``budget`` seconds.
    """
    estimates = {}
    for name, fn in fns.items():
        if warmup:
            fn()
        estimates[name] = _timed(fn)
    total = sum(estimates.values())
    repeats = min_repeats if total <= 0 else math.ceil(budget / total)
    repeats = max(min_repeats, min(max_repeats, repeats))
    samples = {name: [t] for name, t in estimates.items()}
    for _ in range(repeats - 1):
        for name, fn in fns.items():
            samples[name].append(_timed(fn))
    return {name: Timing.of(values) for name, values in samples.items()}


def _timed(fn: Callable[[], Any]) -> float:
    enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start
    finally:
        if enabled:
            gc.enable()


def peak_memory(fn: Callable[[], Any]) -> int:
    """Peak bytes allocated while ``fn()`` runs, as seen by :mod:`tracemalloc`.

    numpy reports its array buffers to tracemalloc, so this covers the
    arrays a solver creates; memory allocated privately by compiled
    libraries outside numpy (e.g. SuperLU's factors) is not included.
    """
    gc.collect()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        fn()
        return int(tracemalloc.get_traced_memory()[1])
    finally:
        tracemalloc.stop()


def relative_error(result: np.ndarray, reference: np.ndarray, start: np.ndarray) -> float:
    """``max |result - reference| / max |reference - start|`` (max over all entries).

    The error of an edited trajectory relative to the size of the edit (the
    reference displacement), the strictest common measure: coordinates are
    much larger than displacements, so an error relative to them would hide
    inaccuracy.
    """
    scale = float(np.max(np.abs(reference - start)))
    err = float(np.max(np.abs(result - reference)))
    if not math.isfinite(err):
        return math.inf
    return err / scale if scale > 0 else err


def fit_exponent(sizes: Sequence[float], times: Sequence[float]) -> float | None:
    """Slope of ``log(time)`` against ``log(n)`` (least squares); None with < 2 points."""
    if len(sizes) < 2:
        return None
    slope, _ = np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(times, float)), 1)
    return float(slope)


def ratio(numerator: float | None, denominator: float | None) -> float | None:
    """``numerator / denominator``, None when either is missing or the denominator is 0."""
    if numerator is None or denominator is None or denominator == 0:
        return None
    return numerator / denominator


# ------------------------------------------------------------- result model


@dataclasses.dataclass(frozen=True)
class Column:
    """One column of a section's table: row key, header, formatter name."""

    key: str
    header: str
    kind: str = "text"  # text time timing bytes sci ratio pct int float bool

    @classmethod
    def shared(cls, name: str) -> Column:
        """A column several sections' tables share: one header text for one figure."""
        return SHARED_COLUMNS[name]


#: The columns of :meth:`Column.shared`, by name.
SHARED_COLUMNS = {
    "n": Column("n", "n", "int"),
    "case": Column("case", "case"),
    "method": Column("method", "method"),
    "note": Column("note", "note"),
    "command": Column("command", "command"),
    "time": Column("time", "time median [min, max] xreps", "timing"),
    "wall time": Column("time", "wall time median [min, max] xreps", "timing"),
}


@dataclasses.dataclass
class Target:
    """A target of the issues, checked against a figure of this run.

    ``passed`` is None when the figure was not measured (section skipped,
    size not run in ``--quick``, peer not finished).
    """

    label: str
    limit: str
    value: str
    passed: bool | None
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class Section:
    """The outcome of one benchmark section."""

    name: str
    title: str
    columns: list[Column] = dataclasses.field(default_factory=list)
    rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    targets: list[Target] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    summary: dict[str, Any] = dataclasses.field(default_factory=dict)
    available: bool = True
    reason: str = ""
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "title": self.title,
            "available": self.available,
            "reason": self.reason,
            "seconds": self.seconds,
            "columns": [dataclasses.asdict(c) for c in self.columns],
            "rows": self.rows,
            "summary": self.summary,
            "targets": [t.as_dict() for t in self.targets],
            "notes": self.notes,
        }


def unavailable(name: str, title: str, reason: str) -> Section:
    """A section whose library pieces are missing."""
    return Section(name=name, title=title, available=False, reason=reason)


def check(label: str, value: float | None, limit: float, *, op: str = "<", unit: str = "",
          kind: str = "float", note: str = "") -> Target:
    """A numeric target ``value op limit``; not measured when ``value`` is None."""
    shown = "not measured" if value is None else format_value(value, kind)
    limit_text = f"{op} {format_value(limit, kind)}"
    if unit and kind != "time":
        limit_text += f" {unit}"
    if value is None:
        passed = None
    elif op == "<":
        passed = value < limit
    elif op == "<=":
        passed = value <= limit
    elif op == ">=":
        passed = value >= limit
    elif op == ">":
        passed = value > limit
    else:  # pragma: no cover - programming error
        raise ValueError(f"unknown comparison {op!r}")
    if passed is False and kind in ("ratio", "float") and shown == format_value(limit, kind):
        # a miss that rounds to the limit is shown to the digits that miss it
        shown = f"{value:.6g}" + ("x" if kind == "ratio" else "")
    return Target(label, limit_text, shown, passed, note)


def check_flag(label: str, value: bool | None, *, note: str = "") -> Target:
    """A yes/no target; not measured when ``value`` is None."""
    shown = "not measured" if value is None else ("yes" if value else "no")
    return Target(label, "yes", shown, value, note)


# ---------------------------------------------------------------- formatting


def size_label(n: int) -> str:
    """``1000`` for small sizes, ``1e4``, ``1e5``, ... for larger powers of ten."""
    exponent = round(math.log10(n)) if n > 0 else 0
    return f"1e{exponent}" if n >= 10_000 and 10**exponent == n else str(n)


def format_time(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.0f} us"
    if seconds < 1.0:
        return f"{seconds * 1e3:.3g} ms"
    return f"{seconds:.3g} s"


def format_value(value: Any, kind: str) -> str:
    """Text of one table cell."""
    if value is None:
        return "-"
    if kind == "time":
        return format_time(value)
    if kind == "timing":
        t = value
        return f"{format_time(t['median'])} [{format_time(t['min'])}, {format_time(t['max'])}]" \
            f" x{t['repeats']}"
    if kind == "bytes":
        return f"{value / 2**20:.3g} MiB" if value >= 2**20 else f"{value / 2**10:.3g} KiB"
    if kind == "sci":
        return f"{value:.2e}" if math.isfinite(value) else str(value)
    if kind == "ratio":
        return f"{value:.3g}x" if math.isfinite(value) else str(value)
    if kind == "ratio4":
        return f"{value:.4f}x" if math.isfinite(value) else str(value)
    if kind == "pct":
        return f"{value * 100:+.3g}%" if math.isfinite(value) else str(value)
    if kind == "int":
        return f"{int(value):d}"
    if kind == "bool":
        return "yes" if value else "no"
    if kind == "float":
        return f"{value:.4g}" if isinstance(value, float) else str(value)
    return str(value)


def machine_info() -> dict[str, Any]:
    """CPU count, platform, interpreter and library versions, load average."""
    from importlib import metadata

    import scipy

    versions = {}
    for name in ("laptraj", "toppra", "click", "pyyaml"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": _cpu_model() or platform.processor() or None,
        "python": sys.version.split()[0],
        "python_executable": sys.executable,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        **versions,
    }
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        info["load_average"] = None
    return info


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as stream:
            for line in stream:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def jsonable(value: Any) -> Any:
    """Plain JSON data: numpy scalars converted, non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    return value

"""Stage reports: what each stage of an edit did, and how long it took.

Every stage run by :func:`laptraj.run_pipeline` leaves one
:class:`StageReport` in :attr:`EditState.reports`: its name, its wall time,
its own figures (``arap``: iterations, cost, converged; ``align``: scale,
rotation, translation; ...) and the text of the warnings it issued. A stage
puts its figures on the state it returns
(``state.replace(points=..., figures={...})``); the pipeline moves them into
the report and clears them for the next stage.

Reports are plain data: figures hold only ``None``, booleans, integers,
finite floats, strings, and lists and string-keyed mappings of those, so
:func:`reports_json` is strict JSON (non-finite numbers become ``null``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import types
import warnings
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from laptraj._records import record
from laptraj.errors import LaptrajWarning


def plain(value: Any) -> Any:
    """``value`` as JSON-ready plain data (numpy scalars and arrays to Python).

    Non-finite floats become ``None``; tuples and arrays become lists.

    Raises
    ------
    TypeError
        For anything that has no JSON form.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()] if value.ndim else plain(value.item())
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    raise TypeError(f"a report figure must be plain data, got {type(value).__name__}")


def warning_text(message: Any) -> str:
    """A warning's message on one line, as the command line prints it."""
    return " ".join(str(message).split())


@record(frozen=True)
class StageReport:
    """What one stage did.

    Attributes
    ----------
    stage : str
        The stage's name.
    seconds : float
        Its wall time (``time.perf_counter``).
    figures : mapping
        The stage's own figures, plain data (read-only); see the README's
        "Reports" section for the keys of each stage.
    warnings : tuple of str
        The laptraj warnings the stage issued, each on one line, with the text
        the command line prints after ``Warning:``.
    """

    stage: str
    seconds: float
    figures: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "seconds", float(self.seconds))
        object.__setattr__(self, "figures", types.MappingProxyType(plain(dict(self.figures))))
        object.__setattr__(self, "warnings", tuple(warning_text(w) for w in self.warnings))

    def __reduce__(self):
        # The read-only figures view does not pickle; a dict copy does (processes, Dask).
        return (StageReport, (self.stage, self.seconds, dict(self.figures), self.warnings))

    def as_dict(self) -> dict[str, Any]:
        """The report as plain data (the form ``--report`` writes)."""
        return {
            "stage": self.stage,
            "seconds": self.seconds,
            "figures": dict(self.figures),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """One line: the stage, its time and its scalar figures."""
        parts = [f"{key}={_short(value)}" for key, value in self.figures.items()
                 if not isinstance(value, (list, dict))]
        if self.warnings:
            parts.append(f"{len(self.warnings)} warning(s)")
        return f"{self.stage}: {self.seconds:.3g} s" + ("; " if parts else "") + ", ".join(parts)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if value is None:
        return "-"
    return str(value).lower() if isinstance(value, bool) else str(value)


def converged(reports: Sequence[StageReport]) -> bool | None:
    """Whether every stage that reports convergence converged (None: none does)."""
    flags = [r.figures["converged"] for r in reports if "converged" in r.figures]
    return all(flags) if flags else None


def reports_json(reports: Sequence[StageReport], **extra: Any) -> str:
    """The reports as strict JSON: ``{..extra, "stages": [report, ...]}``."""
    import json  # here: a run without --report does not load json

    data = {**plain(extra), "stages": [r.as_dict() for r in reports]}
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


@contextlib.contextmanager
def recorded_warnings() -> Iterator[list[warnings.WarningMessage]]:
    """Record the warnings issued in the block, then issue them again.

    The caller sees every warning (the list), and so does whoever catches
    warnings outside the block (the command line prints them), also when the
    block raises.
    """
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:  # type: ignore[assignment]
            warnings.simplefilter("always")
            yield caught
    finally:
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno,
                                   source=w.source)


def laptraj_warnings(caught: Sequence[warnings.WarningMessage],
                     category: type[Warning] = LaptrajWarning) -> tuple[str, ...]:
    """The one-line texts of the recorded warnings of ``category``."""
    return tuple(warning_text(w.message) for w in caught if issubclass(w.category, category))

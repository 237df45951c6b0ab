"""A replanning session: target updates in, plans out, one JSON line each.

The library side of ``laptraj replan``. A :class:`Session` holds one
:class:`~laptraj.editor.Editor` per hold (an update may move the executed
prefix on) and the current targets; :meth:`Session.update` takes one
update, as parsed from a JSON line, and returns the new plan.

An update is a JSON object with any of:

- ``"targets"``: ``{"SAMPLE": [x, y, ...], ...}``: new positions for
  constrained samples (keys are sample indices as text, negative counting
  from the end, or ``start``/``end``); the other targets stay as they were;
- ``"hold_until"``: the last executed sample (``null`` lifts the hold), or
  ``"hold_until_time"``: the same as a time; a hold stays in effect until an
  update changes it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from laptraj.constraints.kinds.hold import JUNCTION, last_executed
from laptraj.constraints.values import ALIASES, beyond, known_keys
from laptraj.editor import Editor
from laptraj.errors import ConstraintError, InputError, excerpt

#: Keys an update may have.
UPDATE_KEYS = ("targets", "hold_until", "hold_until_time")


class Session:
    """The state of a replanning session.

    Parameters
    ----------
    reference : ndarray, shape (n, d)
    indices : array-like of int, shape (k,)
        The constrained samples (from the constraints file), k >= 1.
    targets : array-like, shape (k, d)
        Their targets at the start.
    stages, params, times :
        As for :class:`~laptraj.editor.Editor`.
    hold_until : int, optional
        The hold at the start (from the constraints file).
    """

    def __init__(self, reference, indices, targets, *, stages: Sequence[str],
                 params: Mapping[str, Mapping[str, Any]] | None = None, times=None,
                 hold_until: int | None = None):
        self.free = Editor(reference, indices, stages=stages, params=params, times=times)
        self.n, self.d = self.free.reference.shape
        self.targets = np.array(targets, dtype=float)
        self._slot = {int(i): j for j, i in enumerate(self.free.indices)}
        self.plan: np.ndarray | None = None
        self._pending: tuple | None = None
        self.editor, self._mask = self.free, np.ones(len(self._slot), dtype=bool)
        if hold_until is not None:
            self.editor, self._mask = self._held(hold_until)

    @property
    def hold(self) -> int | None:
        """The last executed sample (None: no hold)."""
        return self.editor.hold

    @property
    def pending_hold(self) -> int | None:
        """The hold of the plan not yet committed (else the current hold)."""
        return self._pending[0].hold if self._pending is not None else self.editor.hold

    def update(self, update: Any, commit: bool = True) -> np.ndarray:
        """Apply one update (a parsed JSON object) and return the new plan (n, d).

        With ``commit=False`` the plan becomes current only on :meth:`commit`
        (once it has been delivered). Raises InputError / ConstraintError
        naming the key at fault; the session is unchanged then.
        """
        if not isinstance(update, dict):
            raise InputError(f"expected a JSON object with {', '.join(UPDATE_KEYS)}, "
                             f"got {type(update).__name__}")
        known_keys(update, UPDATE_KEYS)
        targets, moved = self._targets(update.get("targets", {}))
        editor, mask = self._editor_for(update)
        for key, sample in moved.items():
            if not mask[self._slot[sample]]:
                raise ConstraintError(f"targets[{key!r}]: sample {sample} is held (executed, "
                                      f"or at the junction of the hold until {editor.hold})")
        plan = editor.solve(targets[mask], commit=False)
        self._pending = (editor, mask, targets, plan)
        if commit:
            self.commit()
        return plan

    def commit(self) -> None:
        """Take the last plan :meth:`update` made as the current one (the one a later
        hold keeps the executed samples of)."""
        if self._pending is not None:
            self.editor, self._mask, self.targets, self.plan = self._pending
            self.editor.commit()  # its warm start: the delivered plan
            self._pending = None

    def _held(self, hold: int) -> tuple[Editor, np.ndarray]:
        """An Editor keeping samples 0..hold of the current plan (the recording before
        the first plan), with the alignment of the current plan frozen; constraints
        on executed samples are done and drop out."""
        base = self.free
        pinned = min(hold + JUNCTION, self.n - 1)
        mask = base.indices > pinned
        if not mask.any():
            raise ConstraintError(f"hold_until: {hold} leaves no constrained sample to move "
                                  f"(the last is {int(base.indices.max())})")
        stages = [s for s in base.stages if s != "align"]
        editor = Editor(self.editor.last_reference, base.indices[mask], stages=stages,
                        params={s: base.params[s] for s in stages}, times=base.times,
                        hold_until=hold, executed=self.plan)
        return editor, mask

    def _targets(self, given: Any) -> tuple[np.ndarray, dict[str, int]]:
        """The targets after the update, and the sample each given key moves."""
        if not isinstance(given, dict):
            raise InputError(f"targets: expected an object {{\"SAMPLE\": [x, ...]}}, "
                             f"got {type(given).__name__}")
        targets = self.targets.copy()
        moved: dict[str, int] = {}
        for key, value in given.items():
            sample = self._sample(key)
            twin = next((k for k, other in moved.items() if other == sample), None)
            if twin is not None:
                raise ConstraintError(f"targets: {twin!r} and {key!r} both name sample {sample}")
            moved[key] = sample
            where = f"targets[{key!r}]"
            if (not isinstance(value, list) or len(value) != self.d
                    or not all(_is_number(v) for v in value)):
                raise InputError(f"{where}: expected a list of {self.d} finite numbers")
            for j, v in enumerate(value):  # as in a constraints file
                beyond(float(v), f"{where}[{j}]")
            targets[self._slot[sample]] = value
        return targets, moved

    def _sample(self, key: str) -> int:
        if key in ALIASES:
            value = ALIASES[key]
        elif re.fullmatch(r"[+-]?[0-9]{1,18}", key):
            value = int(key)
        else:
            raise InputError(f"targets: {excerpt(key)} is not a sample index (a whole number "
                             "such as \"-1\", or start/end)")
        sample = value + self.n if value < 0 else value
        if sample not in self._slot:
            known = ", ".join(str(i) for i in sorted(self._slot))
            raise ConstraintError(f"targets: sample {key!r} has no constraint to move "
                                  f"(constrained samples: {known})")
        return sample

    def _editor_for(self, update: Mapping[str, Any]) -> tuple[Editor, np.ndarray]:
        if "hold_until" in update and "hold_until_time" in update:
            raise InputError("give hold_until or hold_until_time, not both")
        if "hold_until" in update:
            value = update["hold_until"]
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise InputError(f"hold_until: expected a sample index or null, got "
                                 f"{_shown(value)}")
            hold = value
            if hold is not None:
                hold = last_executed("index", hold, None, self.n, "hold_until")
        elif "hold_until_time" in update:
            value = update["hold_until_time"]
            if not _is_number(value):
                raise InputError(f"hold_until_time: expected a finite number, got "
                                 f"{_shown(value)}")
            hold = last_executed("time", float(value), self.free.times, self.n,
                                 "hold_until_time")
        else:
            return self.editor, self._mask
        if hold == self.editor.hold:
            return self.editor, self._mask
        if hold is None:
            return self.free, np.ones(len(self._slot), dtype=bool)
        return self._held(hold)


def _shown(value: Any) -> str:
    """A JSON value for a message: null, true and false as JSON spells them, anything
    else as a short excerpt."""
    return json.dumps(value) if value is None or isinstance(value, bool) else excerpt(value)


def _is_number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond the float range
        return False


def _refuse(token: str) -> Any:
    raise InputError(f"{token} is not a JSON number")


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are distinct (JSON itself keeps the last of repeated keys)."""
    found = dict(pairs)
    if len(found) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise InputError(f"key {excerpt(key)} is given twice")
            seen.add(key)
    return found


#: One decoder for every line (``json.loads`` with an option builds a new one per call).
_DECODER = json.JSONDecoder(parse_constant=_refuse, object_pairs_hook=_object)


def parse_update(line: str) -> Any:
    """One JSON line (NaN and Infinity, which are not JSON, are refused)."""
    try:
        return _DECODER.decode(line)
    except json.JSONDecodeError as exc:
        raise InputError(f"not JSON: {exc.msg} at column {exc.colno}") from None
    except RecursionError:
        raise InputError("not JSON: nested too deeply") from None
    except InputError:
        raise
    except ValueError:  # an integer of more digits than Python converts
        raise InputError("a number has too many digits") from None


def plan_line(number: int, plan: np.ndarray, columns: Sequence[str],
              hold: int | None, times: np.ndarray | None = None) -> str:
    """A plan as one JSON line: ``{"line", "hold_until", "columns", ["t",] "points"}``.

    Numbers are the shortest text that reads back to the same float: the
    bytes of ``json.dumps(..., separators=(",", ":"))``, with the numbers
    formatted in numpy all at once (:func:`laptraj.io.shortest.json_numbers`).
    A non-finite number is a ValueError, as for ``json.dumps(...,
    allow_nan=False)``.
    """
    return plan_bytes(number, plan, columns, hold, times).decode("ascii")


def plan_bytes(number: int, plan: np.ndarray, columns: Sequence[str],
               hold: int | None, times: np.ndarray | None = None, end: bytes = b"") -> bytes:
    """:func:`plan_line` as ASCII bytes, followed by ``end``."""
    from laptraj.io.text import json_pieces

    head = json.dumps({"line": number, "hold_until": hold, "columns": list(columns)},
                      separators=(",", ":"))
    parts = [head[:-1].encode()]
    if times is not None:
        parts += [b',"t":', *json_pieces(np.reshape(times, (-1, 1)), False)]
    parts += [b',"points":', *json_pieces(plan, True), b"}", end]
    return b"".join(parts)

"""laptraj._records.record against dataclasses.dataclass: the same behaviour.

Each check builds the same class both ways and compares what users of a
dataclass see: construction (defaults, factories, ``__post_init__``, the
errors of a wrong call), ``repr``, equality, hash, frozen assignment and
deletion, ``dataclasses.fields`` / ``replace`` / ``asdict``, pickling.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
from typing import Any, ClassVar

import pytest

from laptraj._records import record

BOTH = pytest.mark.parametrize("decorate", [dataclasses.dataclass, record],
                               ids=["dataclass", "record"])


def _point(decorate, **options):
    @decorate(**options)
    class Point:
        """A point with a label."""

        x: float
        y: float = 0.0
        tags: list = dataclasses.field(default_factory=list)
        note: str = dataclasses.field(default="", repr=False, compare=False)
        scale: float = dataclasses.field(default=1.0, init=False)

        def __post_init__(self):
            object.__setattr__(self, "scale", abs(self.x) + 1.0)

    return Point


def _behaviour(Point) -> dict[str, Any]:
    p = Point(2.0, tags=("a",))
    out: dict[str, Any] = {
        "repr": repr(p), "eq": p == Point(2.0, 0.0, ("a",), note="other"),
        "ne": p == Point(3.0), "other type": p == (2.0, 0.0),
        "fields": [(f.name, f.init, f.repr, f.compare) for f in dataclasses.fields(p)],
        "replace": repr(dataclasses.replace(p, x=-4.0)), "asdict": dataclasses.asdict(p),
        "copy": copy.deepcopy(p) == p and copy.copy(p) == p,
        "factory": Point(1.0).tags is not Point(1.0).tags,
    }
    for call in (lambda: Point(), lambda: Point(1.0, y=2.0, x=3.0),
                 lambda: Point(1.0, z=2.0), lambda: Point(1.0, scale=2.0)):
        with pytest.raises(TypeError) as error:
            call()
        out.setdefault("errors", []).append(type(error.value))
    try:
        out["hash"] = hash(Point(1.0, tags=("b",))) == hash(Point(1.0, tags=("b",)))
    except TypeError as exc:
        out["hash"] = str(exc)
    return out


@pytest.mark.parametrize("options", [{}, {"frozen": True}, {"frozen": True, "eq": False},
                                     {"eq": False}], ids=["plain", "frozen", "frozen-noeq",
                                                          "noeq"])
def test_a_record_behaves_like_the_dataclass(options):
    want, got = _behaviour(_point(dataclasses.dataclass, **options)), _behaviour(
        _point(record, **options))
    assert got == want
    Point = _point(record, **options)
    assert Point(1.0).scale == 2.0 and Point(-3.0, 1.0).scale == 4.0
    if not options.get("eq", True):
        assert Point.__hash__ is object.__hash__


@record(frozen=True)
class Pickled:
    """A module-level record (pickle finds its class by name)."""

    a: int
    b: list = dataclasses.field(default_factory=list)


def test_frozen_records_pickle():
    item = Pickled(3, [1, 2])
    back = pickle.loads(pickle.dumps(item))
    assert back == item and back is not item and type(back) is Pickled


@BOTH
def test_frozen_instances_refuse_assignment_and_deletion(decorate):
    Point = _point(decorate, frozen=True)
    p = Point(1.0)
    for change in (lambda: setattr(p, "x", 2.0), lambda: setattr(p, "new", 1),
                   lambda: delattr(p, "y")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            change()
    assert p.x == 1.0 and not hasattr(p, "new")


@BOTH
def test_mutable_records_assign_and_are_unhashable(decorate):
    Point = _point(decorate)
    p = Point(1.0)
    p.x = 5.0
    assert p.x == 5.0 and p != Point(1.0) and Point.__hash__ is None


@BOTH
def test_missing_argument_message(decorate):
    Point = _point(decorate)
    with pytest.raises(TypeError, match=r"__init__\(\) missing 1 required positional "
                                        r"argument: 'x'"):
        Point()


@BOTH
def test_class_variables_and_keyword_only_fields(decorate):
    # These take the standard __init__: the same behaviour again.
    @decorate(frozen=True)
    class Limits:
        """Limits."""

        UNITS: ClassVar[str] = "m"
        values: list = dataclasses.field(default_factory=list)
        strict: bool = dataclasses.field(default=False, kw_only=True)

    a = Limits(strict=True)
    assert repr(a) == "test_class_variables_and_keyword_only_fields.<locals>.Limits(values=[], "\
                      "strict=True)"
    assert Limits.UNITS == "m" and Limits() == Limits([], strict=False)
    with pytest.raises(TypeError):
        Limits([], True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.strict = False


def test_subclass_adds_fields():
    @record(frozen=True)
    class Base:
        """Base."""

        a: int

    @record(frozen=True)
    class Child(Base):
        """Child."""

        b: int = 2

    c = Child(1)
    assert repr(c) == "test_subclass_adds_fields.<locals>.Child(a=1, b=2)"
    assert [f.name for f in dataclasses.fields(c)] == ["a", "b"]
    assert c != Base(1) and dataclasses.replace(c, b=3) == Child(1, 3)


def test_recursive_repr_is_guarded():
    @record
    class Node:
        """Node."""

        child: Any = None

    node = Node()
    node.child = node
    assert repr(node) == "test_recursive_repr_is_guarded.<locals>.Node(child=...)"

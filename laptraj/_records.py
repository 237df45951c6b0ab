"""Dataclasses that are quick to define.

:func:`dataclasses.dataclass` compiles every method it writes from source
(``__init__``, ``__repr__``, ``__eq__``, ``__hash__``, and for a frozen class
``__setattr__`` and ``__delattr__``, one ``exec`` each): about a millisecond a
class, tens of milliseconds of every ``laptraj`` process for the classes the
command line loads. :func:`record` lets :mod:`dataclasses` collect the fields
(so ``dataclasses.fields``, ``replace`` and ``asdict`` work as on any
dataclass) and gives the methods as shared functions that behave like the
generated ones: ``__init__`` with the fields in order, their defaults and
factories and ``__post_init__``; the same ``repr``, equality and hash over the
same fields; ``dataclasses.FrozenInstanceError`` on assigning to or deleting an
attribute of a frozen instance. A class with class variables, ``InitVar`` or
keyword-only fields gets the standard ``__init__``.
"""

from __future__ import annotations

import dataclasses
import reprlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar, overload

if TYPE_CHECKING:
    from typing_extensions import dataclass_transform
else:
    def dataclass_transform(**_: Any) -> Callable[[Any], Any]:
        return lambda decorator: decorator

T = TypeVar("T", bound=type)


@overload
def record(cls: T, /) -> T: ...


@overload
def record(*, frozen: bool = False, eq: bool = True) -> Callable[[T], T]: ...


@dataclass_transform(field_specifiers=(dataclasses.field,))
def record(cls: Any = None, /, *, frozen: bool = False, eq: bool = True) -> Any:
    """``dataclasses.dataclass(cls, frozen=frozen, eq=eq)``, quicker to define (see above)."""

    def wrap(cls: T) -> T:
        return _process(cls, frozen, eq)

    return wrap if cls is None else wrap(cls)


def _process(cls: Any, frozen: bool, eq: bool) -> Any:
    own = dict(cls.__dict__)
    dataclasses.dataclass(cls, init=False, repr=False, eq=False)  # the same class, with fields
    fields = dataclasses.fields(cls)
    plain = len(fields) == len(cls.__dataclass_fields__)
    if plain and not any(f.kw_only is True for f in fields) and "__init__" not in own:
        cls.__init__ = _init_method(cls, fields)
    else:  # class variables, InitVar or keyword-only fields: the standard __init__
        del cls.__dataclass_fields__
        del cls.__dataclass_params__
        for name, value in own.items():  # the field specifications the first pass took
            if isinstance(value, dataclasses.Field):
                setattr(cls, name, value)
        dataclasses.dataclass(cls, repr=False, eq=False, frozen=frozen)
        frozen = False  # already guarded
    if "__repr__" not in own:
        cls.__repr__ = _repr_method(tuple(f.name for f in fields if f.repr))
    if eq:
        _add_equality(cls, own, tuple(f.name for f in fields if f.compare),
                      tuple(f.name for f in fields
                            if (f.compare if f.hash is None else f.hash)), frozen)
    if frozen:
        names = frozenset(f.name for f in fields)
        cls.__setattr__ = _frozen_setattr(cls, names)
        cls.__delattr__ = _frozen_delattr(cls, names)
    return cls


def _init_method(cls: type, fields: tuple[dataclasses.Field, ...]) -> Callable[..., None]:
    """The ``__init__`` dataclasses would write: fields in order, defaults, factories,
    fields without ``init`` set from their default, then ``__post_init__``."""
    missing = dataclasses.MISSING
    params = tuple(f.name for f in fields if f.init)
    accepted = frozenset(params)
    required = [f.name for f in fields if f.init and f.default is missing
                and f.default_factory is missing]
    values = tuple((f.name, f.init, f.default, f.default_factory) for f in fields)
    post_init = getattr(cls, "__post_init__", None) is not None
    setter = object.__setattr__
    where = f"{cls.__qualname__}.__init__()"

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        if len(args) > len(params):
            raise TypeError(f"{where} takes {len(params) + 1} positional arguments but "
                            f"{len(args) + 1} were given")
        given = dict(zip(params, args, strict=False))
        for key, value in kwargs.items():
            if key not in accepted:
                raise TypeError(f"{where} got an unexpected keyword argument {key!r}")
            if key in given:
                raise TypeError(f"{where} got multiple values for argument {key!r}")
            given[key] = value
        for name, init, default, factory in values:
            if init and name in given:
                value = given[name]
            elif default is not missing:
                value = default
            elif factory is not missing:
                value = factory()
            else:
                raise TypeError(_missing(where, [n for n in required if n not in given]))
            setter(self, name, value)
        if post_init:
            self.__post_init__()

    __init__.__qualname__ = f"{cls.__qualname__}.__init__"
    return __init__


def _repr_method(names: tuple[str, ...]) -> Callable[[Any], str]:
    @reprlib.recursive_repr()
    def __repr__(self: Any) -> str:
        inner = ", ".join(f"{name}={getattr(self, name)!r}" for name in names)
        return f"{type(self).__qualname__}({inner})"

    return __repr__


def _add_equality(cls: Any, own: dict[str, Any], compared: tuple[str, ...],
                  hashed: tuple[str, ...], frozen: bool) -> None:
    """``__eq__`` over ``compared`` and the hash dataclasses would give (eq=True)."""
    if "__eq__" not in own:
        def __eq__(self: Any, other: Any) -> Any:
            if other.__class__ is self.__class__:
                return (tuple(getattr(self, n) for n in compared)
                        == tuple(getattr(other, n) for n in compared))
            return NotImplemented

        cls.__eq__ = __eq__
    explicit = own.get("__hash__", dataclasses.MISSING)
    if explicit is not dataclasses.MISSING and not (explicit is None and "__eq__" in own):
        return  # the class's own __hash__
    if not frozen:
        cls.__hash__ = None
        return

    def __hash__(self: Any) -> int:
        return hash(tuple(getattr(self, n) for n in hashed))

    cls.__hash__ = __hash__


def _missing(where: str, names: list[str]) -> str:
    """Python's message for missing arguments ("missing 2 required positional ...")."""
    quoted = [repr(n) for n in names]
    listed = quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " and " + quoted[-1]
    plural = "s" if len(names) > 1 else ""
    return f"{where} missing {len(names)} required positional argument{plural}: {listed}"


def _frozen_setattr(cls: type, names: frozenset[str]) -> Callable[[Any, str, Any], None]:
    def __setattr__(self: Any, name: str, value: Any) -> None:
        if type(self) is cls or name in names:
            raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")
        object.__setattr__(self, name, value)

    return __setattr__


def _frozen_delattr(cls: type, names: frozenset[str]) -> Callable[[Any, str], None]:
    def __delattr__(self: Any, name: str) -> None:
        if type(self) is cls or name in names:
            raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}")
        object.__delattr__(self, name)

    return __delattr__

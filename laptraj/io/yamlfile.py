"""Safe YAML loading that remembers where each mapping and list started.

Only PyYAML's safe loader is used (libyaml's when present, with the same
rules); tags that construct Python objects are refused, and so are repeated
keys, keys that are lists or mappings, recursive aliases and aliases that
repeat more than :data:`ALIAS_LIMIT` values. Numbers are YAML 1.2's, decimal
only: ``010``, ``1:30``, ``1_000`` and ``0x10`` stay text.
Mappings come back as :class:`Located` dicts and lists as
:class:`LocatedList`, carrying the 1-based line they start on, so error
messages can point at the line of a bad constraint.
"""

from __future__ import annotations

import re
from typing import IO, Any

import yaml

from laptraj.errors import InputError, excerpt


class Located(dict):
    """A YAML mapping with the line it starts on (and, for whole files, their name); the
    document's own mapping also with the line of each key (``key_lines``)."""

    line: int = 0
    source: str | None = None
    key_lines: dict | None = None


class LocatedList(list):
    """A YAML sequence with the line it starts on."""

    line: int = 0


#: Aliases may repeat at most this many values in all (a "billion laughs"
#: file of a few hundred bytes would otherwise expand to gigabytes).
ALIAS_LIMIT = 100_000

# YAML 1.2 core-schema numbers, decimal only. YAML 1.1's octal (010),
# sexagesimal (1:30), underscores (1_000), hex and binary are left as text,
# so they are an error wherever a number belongs, never a guessed number.
_INT = re.compile(r"^[-+]?(?:0|[1-9][0-9]*)$")
_FLOAT = re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+\.[0-9]*)(?:[eE][-+]?[0-9]+)?"
                    r"|[-+]?[0-9]+[eE][-+]?[0-9]+"
                    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")
_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
_STR_TAG = "tag:yaml.org,2002:str"
_BOOL_TAG = "tag:yaml.org,2002:bool"
#: PyYAML's (YAML 1.1) boolean words, matched without case.
_BOOL = yaml.constructor.SafeConstructor.bool_values


def _where(node: yaml.Node) -> str:
    return f"line {node.start_mark.line + 1}"


def _mapping(loader: yaml.constructor.SafeConstructor, node: yaml.MappingNode) -> Located:
    seen: set = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise InputError(f"{_where(key_node)}: a key must be a plain value, not a "
                             f"{'list' if isinstance(key, list) else 'mapping'} "
                             f"({excerpt(key)})") from None
        if key in seen:
            raise InputError(f"{_where(key_node)}: duplicate key {excerpt(key)} (each key may "
                             "appear once in a mapping)")
        seen.add(key)
    out = Located(loader.construct_mapping(node, deep=True))
    out.line = node.start_mark.line + 1
    return out


def _sequence(loader: yaml.constructor.SafeConstructor, node: yaml.SequenceNode) -> LocatedList:
    out = LocatedList(loader.construct_sequence(node, deep=True))
    out.line = node.start_mark.line + 1
    return out


def _int(loader: yaml.constructor.SafeConstructor | None, node: yaml.ScalarNode) -> int:
    text = node.value if loader is None else loader.construct_scalar(node)
    if not _INT.match(text):  # an explicit !!int tag on something else
        raise InputError(f"{_where(node)}: {excerpt(text)} is not a decimal integer")
    try:
        return int(text)
    except ValueError:  # more digits than Python converts
        raise InputError(f"{_where(node)}: the integer {excerpt(text)} is too long") from None


def _float(loader: yaml.constructor.SafeConstructor | None, node: yaml.ScalarNode) -> float:
    text = node.value if loader is None else loader.construct_scalar(node)
    if _INT.match(text):
        return float(int(text)) if len(text) < 400 else float(text)
    if not _FLOAT.match(text):
        raise InputError(f"{_where(node)}: {excerpt(text)} is not a YAML 1.2 number")
    return float(text.replace(".inf", "inf").replace(".Inf", "inf").replace(".INF", "inf")
                 .replace(".nan", "nan").replace(".NaN", "nan").replace(".NAN", "nan"))


def _bool(loader: yaml.constructor.SafeConstructor | None, node: yaml.ScalarNode) -> bool:
    text = node.value if loader is None else loader.construct_scalar(node)
    if text.lower() not in _BOOL:  # an explicit !!bool tag on something else
        raise InputError(f"{_where(node)}: {excerpt(text)} is not a boolean (true or false)")
    return _BOOL[text.lower()]


def _timestamp(loader: yaml.constructor.SafeConstructor, node: yaml.ScalarNode) -> Any:
    try:
        return yaml.constructor.SafeConstructor.construct_yaml_timestamp(loader, node)
    except (AttributeError, ValueError):  # no date (an explicit tag) or no such day
        raise InputError(f"{_where(node)}: {excerpt(loader.construct_scalar(node))} is not a "
                         "valid date or time") from None


def _check_aliases(root: yaml.Node) -> None:
    """Refuse aliases that refer to their own container or repeat too many values.

    ``size`` is the number of values a node stands for with aliases expanded;
    each further use of an already seen node adds its size to ``repeated``.
    Iterative, so deep nesting costs no Python recursion.
    """
    size: dict[int, int] = {}
    open_nodes: set[int] = set()
    repeated = 0
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            open_nodes.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in _children(node))
            continue
        if key in size or key in open_nodes:
            if key in open_nodes:
                raise InputError(f"{_where(node)}: an alias refers to the value that "
                                 "contains it (recursive data is not accepted)")
            repeated += size[key]
            if repeated > ALIAS_LIMIT:
                raise InputError(f"{_where(node)}: aliases repeat this value past "
                                 f"{ALIAS_LIMIT} values in all; write the data out instead")
            continue
        if isinstance(node, yaml.ScalarNode):
            size[key] = 1
            continue
        open_nodes.add(key)
        stack.append((node, True))
        # Children already counted within this node are uses of an alias too.
        stack.extend((child, False) for child in reversed(_children(node)))


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


class _Unusual(Exception):
    """A document :func:`_construct` leaves to PyYAML's constructor (and its messages)."""




def _scalar(node: yaml.ScalarNode) -> Any:
    tag = node.tag
    if tag == _STR_TAG:
        return node.value
    if tag == _FLOAT_TAG:
        return _float(None, node)
    if tag == _INT_TAG:
        return _int(None, node)
    if tag == "tag:yaml.org,2002:null":
        return None
    if tag == _BOOL_TAG:
        return _bool(None, node)
    raise _Unusual


def _construct(root: yaml.Node) -> Any:
    """The document of ``root``, as the loader's constructors make it, for documents of
    plain mappings, lists, strings, numbers, booleans and nulls, with distinct plain
    keys; anything else raises :class:`_Unusual`. One pass over the nodes (an alias gives
    the same object), without PyYAML's per-node generators: several times faster."""
    done: dict[int, Any] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, ready = stack.pop()
        if id(node) in done:
            continue
        if isinstance(node, yaml.ScalarNode):
            done[id(node)] = _scalar(node)
            continue
        if not ready:
            stack.append((node, True))
            stack.extend((child, False) for child in _children(node))
            continue
        if isinstance(node, yaml.MappingNode):
            if node.tag != yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG:
                raise _Unusual
            out: Any = Located()
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    raise _Unusual
                key = done[id(key_node)]
                if key in out or key_node.tag not in _KEY_TAGS:
                    raise _Unusual
                out[key] = done[id(value_node)]
        else:
            if node.tag != yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG:
                raise _Unusual
            out = LocatedList([done[id(child)] for child in node.value])
        out.line = node.start_mark.line + 1
        done[id(node)] = out
    return done[id(root)]


#: Key tags :func:`_construct` takes (a merge key ``<<`` or value key ``=`` is PyYAML's).
_KEY_TAGS = frozenset({_STR_TAG, _INT_TAG, _FLOAT_TAG, "tag:yaml.org,2002:null", _BOOL_TAG})


def _loader(base: Any) -> type:
    """``base`` (PyYAML's safe loader, pure Python or libyaml) with laptraj's rules."""

    class Loader(base):  # type: ignore[misc, valid-type]
        def get_single_data(self) -> Any:
            node = self.get_single_node()
            if node is None:
                return None
            if "&" in self.laptraj_text:  # (no anchor, no alias)
                _check_aliases(node)
            try:
                data = _construct(node)
            except _Unusual:
                data = self.construct_document(node)
            if isinstance(data, Located) and isinstance(node, yaml.MappingNode):
                # distinct keys, in the file's order (a merge key << is refused)
                data.key_lines = {key: key_node.start_mark.line + 1
                                  for key, (key_node, _) in zip(data, node.value, strict=True)}
            return data

        def __init__(self, stream: str) -> None:
            super().__init__(stream)
            self.laptraj_text = stream

    # Number resolution from scratch: drop YAML 1.1's int/float patterns.
    Loader.yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in entries if tag not in (_INT_TAG, _FLOAT_TAG)]
        for first, entries in base.yaml_implicit_resolvers.items()
    }
    Loader.add_implicit_resolver(_INT_TAG, _INT, list("-+0123456789"))
    Loader.add_implicit_resolver(_FLOAT_TAG, _FLOAT, list("-+0123456789."))
    Loader.add_constructor(_INT_TAG, _int)
    Loader.add_constructor(_FLOAT_TAG, _float)
    Loader.add_constructor(_BOOL_TAG, _bool)
    Loader.add_constructor("tag:yaml.org,2002:timestamp", _timestamp)
    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)
    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _sequence)
    return Loader


#: The pure-Python loader: the reference, and the one whose messages are reported.
PY_LOADER = _loader(yaml.SafeLoader)
#: libyaml's parser with the same resolver and constructors, when PyYAML has it.
C_LOADER = _loader(yaml.CSafeLoader) if getattr(yaml, "__with_libyaml__", False) else None


def _load(text: str, source: str, loader: type) -> Any:
    try:
        return yaml.load(text, Loader=loader)  # noqa: S506 - a SafeLoader subclass
    except InputError as exc:
        raise InputError(f"{source}: {exc}".replace(f"{source}: line ", f"{source}:")) from None
    except RecursionError:
        raise InputError(f"{source}: the YAML is nested too deeply") from None
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        where = f"{source}:{mark.line + 1}" if mark else source
        raise InputError(f"{where}: {exc.problem} (only plain YAML data is accepted)") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark else source
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InputError(f"{where}: not valid YAML: {problem}") from None


def load_yaml(stream: IO[str] | str, source: str, *, loader: type | None = None) -> Any:
    """Parse one YAML document safely; raise InputError naming ``source`` and the line.

    libyaml's parser is used when present (several times faster); on any error
    the document is parsed again with the pure-Python one, so messages do not
    depend on whether libyaml is installed. ``loader`` forces one (tests).
    """
    text = stream if isinstance(stream, str) else stream.read()
    if loader is not None:
        return _load(text, source, loader)
    if C_LOADER is not None:
        try:
            return _load(text, source, C_LOADER)
        except InputError:
            pass
    return _load(text, source, PY_LOADER)


def line_of(value: Any, source: str) -> str:
    """``source:line`` for a located value, else ``source``."""
    line = getattr(value, "line", 0)
    return f"{source}:{line}" if line else source


def key_line_of(mapping: Any, key: Any, source: str) -> str:
    """``source:line`` of ``key`` in a document's mapping, else :func:`line_of` the mapping."""
    line = (getattr(mapping, "key_lines", None) or {}).get(key, 0)
    return f"{source}:{line}" if line else line_of(mapping, source)

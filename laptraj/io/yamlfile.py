"""Safe YAML loading that remembers where each mapping and list started.

Only PyYAML's safe loader is used; tags that construct Python objects are
refused. Mappings come back as :class:`Located` dicts and lists as
:class:`LocatedList`, carrying the 1-based line they start on, so error
messages can point at the line of a bad constraint.
"""

from __future__ import annotations

import re
from typing import IO, Any

import yaml

from laptraj.errors import InputError


class Located(dict):
    """A YAML mapping with the line it starts on."""

    line: int = 0


class LocatedList(list):
    """A YAML sequence with the line it starts on."""

    line: int = 0


class _Loader(yaml.SafeLoader):
    pass


def _mapping(loader: _Loader, node: yaml.MappingNode) -> Located:
    seen: set = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise InputError(
                f"line {key_node.start_mark.line + 1}: duplicate key {key!r} (each key may appear "
                "once in a mapping)"
            )
        seen.add(key)
    out = Located(loader.construct_mapping(node, deep=True))
    out.line = node.start_mark.line + 1
    return out


def _sequence(loader: _Loader, node: yaml.SequenceNode) -> LocatedList:
    out = LocatedList(loader.construct_sequence(node, deep=True))
    out.line = node.start_mark.line + 1
    return out


# YAML 1.2 floats: PyYAML (YAML 1.1) reads 1e3 and 1.0e3 as text.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)
_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)
_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _sequence)


def load_yaml(stream: IO[str] | str, source: str) -> Any:
    """Parse one YAML document safely; raise InputError naming ``source`` and the line."""
    try:
        return yaml.load(stream, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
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


def line_of(value: Any, source: str) -> str:
    """``source:line`` for a located value, else ``source``."""
    line = getattr(value, "line", 0)
    return f"{source}:{line}" if line else source

"""Hostile YAML: unhashable keys, alias bombs, YAML 1.1 numbers, and both PyYAML loaders alike.

Every constraints, trajectory and pipeline file goes through
:func:`laptraj.io.yamlfile.load_yaml`; its rules are checked here, then
end to end for each kind of file through ``laptraj edit``.
"""

from __future__ import annotations

import glob
import math
import os
import time
from pathlib import Path

import pytest
import yaml

from laptraj.errors import InputError, excerpt
from laptraj.io import yamlfile
from laptraj.io.yamlfile import ALIAS_LIMIT, C_LOADER, PY_LOADER, load_yaml
from tests.cli.test_edit_errors import check_failure, populate, run_inprocess, snapshot

ROOT = Path(__file__).resolve().parents[2]
LOADERS = [PY_LOADER] + ([C_LOADER] if C_LOADER is not None else [])


def bomb(levels: int = 9, width: int = 9, inline: bool = True) -> str:
    """Billion laughs: ``width ** levels`` values from a few hundred bytes.

    ``inline`` nests the anchors inside one flow value (no top-level anchors).
    """
    value = "&a0 [" + ",".join(["lol"] * width) + "]"
    for k in range(1, levels):
        value = f"&a{k} [{value}," + ",".join([f"*a{k - 1}"] * (width - 1)) + "]"
    return value if inline else value


# ---------------------------------------------------------------- load_yaml rules


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
@pytest.mark.parametrize("text, line", [
    ("? [a, b]\n: 1\n", 1),
    ("x: 1\n? {a: 1}\n: 2\n", 2),
    ("- {[1, 2]: 3}\n", 1),
])
def test_a_list_or_mapping_as_a_key_is_one_error(loader, text, line):
    with pytest.raises(InputError, match=rf"^f\.yaml:{line}: a key must be a plain value"):
        load_yaml(text, "f.yaml", loader=loader)


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
def test_an_inline_alias_bomb_is_refused_fast_with_a_short_message(loader):
    text = f"constraints:\n  - index: 0\n    position: {bomb()}\n"
    assert len(text) < 600
    started = time.process_time()
    with pytest.raises(InputError, match=rf"aliases repeat this value past {ALIAS_LIMIT}") as info:
        load_yaml(text, "f.yaml", loader=loader)
    assert time.process_time() - started < 5  # 9**9 values would take minutes and GBs
    assert len(str(info.value)) < 200


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
def test_aliases_within_the_limit_are_fine(loader):
    text = "a: &v [1.0, 2.0]\nb: [" + ", ".join(["*v"] * 1000) + "]\n"
    data = load_yaml(text, "f.yaml", loader=loader)
    assert data["b"] == [[1.0, 2.0]] * 1000


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
def test_a_recursive_alias_is_refused(loader):
    with pytest.raises(InputError, match=r"^f\.yaml:1: an alias refers to the value"):
        load_yaml("a: &x [1, *x]\n", "f.yaml", loader=loader)


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
@pytest.mark.parametrize("text, value", [
    ("010", "010"), ("0o10", "0o10"), ("0x1F", "0x1F"), ("0b11", "0b11"), ("1:30", "1:30"),
    ("1_000", "1_000"), ("1_000.5", "1_000.5"), ("08", "08"), ("+.5e", "+.5e"),
    ("12", 12), ("-7", -7), ("0", 0), ("1e3", 1000.0), ("1.0e+3", 1000.0), ("-2.5E-1", -0.25),
    (".5", 0.5), ("7.", 7.0), ("007.5", 7.5), ("-.inf", -math.inf), ("1e400", math.inf),
])
def test_numbers_are_yaml_1_2_decimal(loader, text, value):
    assert load_yaml(f"v: {text}\n", "f.yaml", loader=loader) == {"v": value}


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
@pytest.mark.parametrize("text", ["!!int 1_0", "!!int 010", "!!float 1_0", "!!float 0x10",
                                  "!!float infinity", "!!int " + "9" * 5000])
def test_explicit_number_tags_follow_the_same_rules(loader, text):
    with pytest.raises(InputError, match=r"^f\.yaml:1: ") as info:
        load_yaml(f"v: {text}\n", "f.yaml", loader=loader)
    assert len(str(info.value)) < 200


def test_excerpt_is_short_for_huge_and_deep_values():
    deep: list = []
    for _ in range(1000):
        deep = [deep]
    for value in ["x" * 10**6, list(range(10**6)), {str(i): i for i in range(10**5)}, deep]:
        assert len(excerpt(value)) <= 90
    assert excerpt("abc") == "'abc'"
    import numpy as np

    assert excerpt(np.float64(1.5)) == "1.5"
    from laptraj.io.yamlfile import Located, LocatedList

    assert len(excerpt(Located({f"k{i}": i for i in range(10**5)}))) <= 90
    assert excerpt(LocatedList(range(10**5))).endswith("...]")


# ------------------------------------------------------ both loaders, one answer


def corpus() -> list[Path]:
    files = sorted(glob.glob(str(ROOT / "tests/golden/*/*.yaml")))
    files += sorted(glob.glob(str(ROOT / "samples/*.yaml")))
    return [Path(f) for f in files]


BAD_DOCUMENTS = [
    "a: [1, 2\n", "a: b: c\n", "\t- a\n", "a: {x: 1, x: 2}\n", "a: *missing\n",
    "a: !!python/object:os.system x\n", "a: !!python/name:os.system\n", "- [\n" * 3,
    "a: 'unterminated\n", "%YAML 9.9\n---\na: 1\n", "a: 1\n---\nb: 2\n", "? [a]\n: 1\n",
    "a: &x [*x]\n", f"a: {bomb()}\n", "[" * 5000 + "]" * 5000, "a: !!int 1_0\n",
    "\x00", "a: |\n b\nc\n", "key: value\n  bad indent: 1\n", "a: @x\n",
]


@pytest.mark.skipif(C_LOADER is None, reason="PyYAML without libyaml")
@pytest.mark.parametrize("path", corpus(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_both_loaders_read_every_bundled_file_alike(path):
    text = path.read_text(encoding="utf-8")
    python, c = (load_yaml(text, "f.yaml", loader=L) for L in (PY_LOADER, C_LOADER))
    assert python == c
    assert repr(python) == repr(c)  # also the types: int stays int, float float


def shape(value):
    """``value`` with every container's type and line and every scalar's type spelled out."""
    if isinstance(value, dict):
        return ("map", type(value).__name__, getattr(value, "line", None),
                [(shape(k), shape(v)) for k, v in value.items()])
    if isinstance(value, list):
        return ("list", type(value).__name__, getattr(value, "line", None),
                [shape(v) for v in value])
    return (type(value).__name__, repr(value))


#: Documents the one-pass construction leaves to PyYAML's (tags, merge keys, equal keys
#: of two types, an alias), or takes itself (booleans, nulls, explicit plain tags).
UNUSUAL_DOCUMENTS = [
    "a: &x [1, {b: 2}]\nc: *x\n", "a: yes\nb: Off\nc: ~\nd: null\ne: !!bool maybe\n",
    "<<: {a: 1}\nb: 2\n", "1: a\n1.0: b\n", "!!set {a, b}\n", "a: !!binary aGVsbG8=\n",
    "x: 2001-12-14\n", "- !!str 1\n- !!float 3\n- !!int 4\n", "= : 3\n", "[]\n", "{}\n",
    "!!int [1]\n", "- !!map {a: 1}\n- !!seq [2]\n", "true: 1\nnull: 2\n.inf: 3\n",
]


@pytest.mark.parametrize("loader", LOADERS, ids=lambda L: L.__mro__[1].__name__)
@pytest.mark.parametrize("text", [p.read_text(encoding="utf-8") for p in corpus()]
                         + UNUSUAL_DOCUMENTS, ids=lambda t: repr(t[:20]))
def test_the_one_pass_construction_equals_pyyamls(loader, text):
    class Reference(loader):  # PyYAML's constructor, node by node
        def get_single_data(self):
            node = self.get_single_node()
            yamlfile._check_aliases(node)
            return self.construct_document(node)

    def outcome(how):
        try:
            return shape(load_yaml(text, "f.yaml", loader=how))
        except InputError as exc:
            return str(exc)

    assert outcome(loader) == outcome(Reference)


def test_the_one_pass_construction_takes_plain_documents_itself():
    node = yaml.compose("a: [1, 2.5, x, true, null]\nb: {c: -3}\n", Loader=PY_LOADER)
    data = yamlfile._construct(node)
    assert shape(data)[3][0][1][3] == [("int", "1"), ("float", "2.5"), ("str", "'x'"),
                                       ("bool", "True"), ("NoneType", "None")]
    assert data == {"a": [1, 2.5, "x", True, None], "b": {"c": -3}}
    assert (data.line, data["a"].line, data["b"].line) == (1, 1, 2)
    with pytest.raises(yamlfile._Unusual):
        yamlfile._construct(yaml.compose("a: !!set {x}\n", Loader=PY_LOADER))


def test_the_corpus_is_not_empty():
    assert len(corpus()) >= 10


@pytest.mark.skipif(C_LOADER is None, reason="PyYAML without libyaml")
@pytest.mark.parametrize("text", BAD_DOCUMENTS, ids=range(len(BAD_DOCUMENTS)))
def test_load_yaml_reports_the_same_error_with_or_without_libyaml(text, monkeypatch):
    with pytest.raises(InputError) as with_c:
        load_yaml(text, "f.yaml")
    monkeypatch.setattr("laptraj.io.yamlfile.C_LOADER", None)
    with pytest.raises(InputError) as without_c:
        load_yaml(text, "f.yaml")
    assert str(with_c.value) == str(without_c.value)
    assert str(with_c.value).startswith("f.yaml")
    assert len(str(with_c.value)) < 300


@pytest.mark.skipif(C_LOADER is None, reason="PyYAML without libyaml")
def test_the_c_loader_is_the_one_used_for_good_files(monkeypatch):
    used = []
    real = yaml.load

    def spy(stream, Loader):  # noqa: N803 - PyYAML's name
        used.append(Loader)
        return real(stream, Loader=Loader)

    monkeypatch.setattr(yaml, "load", spy)
    assert load_yaml("a: [1, 2.5, 1e3]\n", "f.yaml") == {"a": [1, 2.5, 1000.0]}
    assert used == [C_LOADER]


# ----------------------------------------------------- end to end, each kind of file

TRAJ_YAML = "columns: [x, y]\npoints:\n" + "".join(
    f"  - [{i}.0, {(i * i) % 7}.0]\n" for i in range(12))
PIPELINE = "stages: [align, laplace]\n"


def edit_case(files: dict, args: list[str], *needles: str, code: int = 1, tmp_path: Path):
    populate(tmp_path, files)
    before = snapshot(tmp_path)
    outcome = run_inprocess([*args, "-o", "out.csv"], tmp_path)
    message = check_failure(outcome, code, needles)
    assert snapshot(tmp_path) == before
    assert len(message) < 400
    return message


HOSTILE_VALUES = {
    "unhashable-key": ("{? [a, b]: 1}", "a key must be a plain value"),
    "alias-bomb": (bomb(), "aliases repeat"),
    "octal": ("010", "010"),
    "sexagesimal": ("1:30", "1:30"),
    "underscore": ("1_000", "1_000"),
    "hex": ("0x10", "0x10"),
    "not-a-boolean": ("!!bool maybe", "'maybe' is not a boolean"),
    "no-such-day": ("2001-02-30", "'2001-02-30' is not a valid date or time"),
    "not-a-date": ("!!timestamp soon", "'soon' is not a valid date or time"),
    # an integer beyond the float range (an OverflowError traceback in float())
    "huge-integer": ("1" + "0" * 400, "100000000000000000...0000000000000000000"),
}


@pytest.mark.parametrize("kind", sorted(HOSTILE_VALUES))
@pytest.mark.parametrize("slot", ["index", "position", "weight"])
def test_hostile_values_in_a_constraints_file(kind, slot, tmp_path):
    value, needle = HOSTILE_VALUES[kind]
    entry = {"index": f"index: {value}\n    position: [1.0, 1.0]",
             "position": f"index: 0\n    position: [1.0, {value}]",
             "weight": f"index: 0\n    position: [1.0, 1.0]\n    weight: {value}"}[slot]
    c = f"constraints:\n  - {entry}\n  - index: -1\n    position: [9.0, 2.0]\n"
    edit_case({"c.yaml": c}, ["traj.csv", "-c", "c.yaml"], "c.yaml", needle, tmp_path=tmp_path)


@pytest.mark.parametrize("kind", sorted(HOSTILE_VALUES))
def test_hostile_values_in_a_trajectory_file(kind, tmp_path):
    value, needle = HOSTILE_VALUES[kind]
    traj = TRAJ_YAML.replace("[3.0, 2.0]", f"[3.0, {value}]")
    assert traj != TRAJ_YAML
    edit_case({"t.yaml": traj}, ["t.yaml", "-c", "moves.yaml"], "t.yaml", needle,
              tmp_path=tmp_path)


@pytest.mark.parametrize("kind", sorted(HOSTILE_VALUES))
def test_hostile_values_in_a_pipeline_file(kind, tmp_path):
    value, needle = HOSTILE_VALUES[kind]
    edit_case({"p.yaml": f"{PIPELINE}laplace: {{omega: {value}}}\n"},
              ["traj.csv", "-c", "moves.yaml", "--config", "p.yaml"], "p.yaml", needle,
              tmp_path=tmp_path)


@pytest.mark.parametrize(("text", "needle"), [
    ("constraints:\n  - {index: 0, position: [1.0, 1.0], ~: 1, foo: 2}\n",
     "c.yaml:2: constraints[0]: unknown key None"),
    ("constraints:\n  - {index: 0, position: [1.0, 1.0]}\n1: 2\nfoo: 3\n",
     "c.yaml:3: unknown key 1"),
    ("constraints:\n  - {index: 0, position: [1.0, 1.0]}\nobstacles:\n"
     "  - sphere: {center: [5, 0.5], radius: 0.3, ~: 1, a: 2}\n",
     "c.yaml:4: obstacles[0]: sphere: unknown key None"),
])
def test_unknown_keys_of_mixed_types_are_named(text, needle, tmp_path):
    """A null or number key beside an unknown text key: a TypeError traceback (sorting)."""
    edit_case({"c.yaml": text}, ["traj.csv", "-c", "c.yaml"], needle, tmp_path=tmp_path)


@pytest.mark.parametrize(("files", "args", "needle"), [
    ({"c.yaml": "constraints:\n  - {index: 0, position: [1.0, 1.0]}\n\nobstacle: []\n"},
     ["traj.csv", "-c", "c.yaml"], "c.yaml:4: unknown key 'obstacle'"),
    ({"p.yaml": f"{PIPELINE}laplace: {{hard: true}}\nlaplce: {{}}\n"},
     ["traj.csv", "-c", "moves.yaml", "--config", "p.yaml"], "p.yaml:3: unknown key 'laplce'"),
    ({"t.yaml": TRAJ_YAML + "colour: red\n"}, ["t.yaml", "-c", "moves.yaml"],
     "t.yaml:15: unknown key 'colour'"),
])
def test_an_unknown_key_of_a_file_names_its_own_line(files, args, needle, tmp_path):
    """The line of the file's first key was named (line 1), wherever the unknown key was."""
    edit_case(files, args, needle, tmp_path=tmp_path)


def test_a_pipeline_key_named_source_is_an_unknown_key(tmp_path):
    edit_case({"p.yaml": f"{PIPELINE}__source__: elsewhere.yaml\n"},
              ["traj.csv", "-c", "moves.yaml", "--config", "p.yaml"], "p.yaml",
              "unknown key '__source__'", tmp_path=tmp_path)


def test_a_pipeline_error_still_names_its_file(tmp_path):
    message = edit_case({"p.yaml": "stages: [align, bogus]\n"},
                        ["traj.csv", "-c", "moves.yaml", "--config", "p.yaml"], "bogus",
                        tmp_path=tmp_path)
    assert "p.yaml" in message and "elsewhere" not in message
    assert os.path.basename("p.yaml") in message


def test_a_huge_written_out_value_is_quoted_as_a_short_excerpt(tmp_path):
    huge = "{" + ", ".join(f"k{i}: {i}" for i in range(50_000)) + "}"
    c = f"constraints:\n  - index: 0\n    position: {huge}\n"
    message = edit_case({"c.yaml": c}, ["traj.csv", "-c", "c.yaml"], "c.yaml:2",
                        "expected a list of coordinates", tmp_path=tmp_path)
    assert "k0" in message and "k49999" not in message


def test_the_command_line_caps_any_error_line():
    from laptraj_cli.common import MESSAGE_LIMIT, fail

    text = fail("f.csv: " + "x" * 10**6 + " the end").format_message()
    assert len(text) <= MESSAGE_LIMIT and text.startswith("f.csv: ") and text.endswith("the end")


@pytest.mark.parametrize("entry", [
    "  - index: -1e308\n    position: [1.0, 1.0]\n",
    "  - index: -1\n    position: [1.0, 1.0]\nhold: {until: 1e300}\n",
])
def test_a_huge_index_is_quoted_short(entry, tmp_path):
    message = edit_case({"c.yaml": f"constraints:\n{entry}"}, ["traj.csv", "-c", "c.yaml"],
                        "c.yaml", "is out of range for 30 samples", "...", tmp_path=tmp_path)
    assert len(message) < 160

"""YAML loading: marks, YAML 1.1 traps, duplicate keys, errors, merges, --set overrides."""

import math
import textwrap

import pytest

from actsense.engine.errors import ActsenseError, SpecError
from actsense.engine.spec.yamlio import apply_overrides, load_yaml, load_yaml_text, resolve_plain


def load(text, file="t.yaml"):
    return load_yaml_text(textwrap.dedent(text), file)


def spec_error(text):
    with pytest.raises(SpecError) as info:
        load(text)
    return info.value


# --- marks ------------------------------------------------------------------------------

MARKED = """\
name: demo
subtasks:
  S1:
    inference:
      sigma_p: 0.5
    probes:
      - x
      - {a: 1}
"""


def test_marks_key_and_value_positions():
    y = load(MARKED)
    m = y.marks
    assert m.key(("name",)) == (1, 1)
    assert m.value(("name",)) == (1, 7)
    assert m.key(("subtasks", "S1", "inference", "sigma_p")) == (5, 7)
    assert m.value(("subtasks", "S1", "inference", "sigma_p")) == (5, 16)
    assert m.key(("subtasks", "S1", "probes", 0)) is None  # list items have no key
    assert m.value(("subtasks", "S1", "probes", 0)) == (7, 9)
    assert m.value(("subtasks", "S1", "probes", 1, "a")) == (8, 13)
    assert m.key(("nope",)) is None and ("nope",) not in m


def test_locate_walks_up_and_prefers_key_for_block_values():
    m = load(MARKED).marks
    # scalar: the value; block mapping: its key line; unknown child: nearest ancestor's key
    assert m.locate(("subtasks", "S1", "inference", "sigma_p")) == ("t.yaml", 5, 16)
    assert m.locate(("subtasks", "S1", "inference")) == ("t.yaml", 4, 5)
    assert m.locate(("subtasks", "S1", "inference", "missing", "deeper")) == ("t.yaml", 4, 5)
    assert m.locate(("subtasks", "S1", "inference", "sigma_p"), "key") == ("t.yaml", 5, 7)
    assert m.locate(("elsewhere",)) == ("t.yaml", 1, 1)


# --- YAML 1.1 traps and YAML 1.2 scalars -------------------------------------------------


def test_on_yes_no_keys_stay_strings():
    y = load("on: contact\noff: 1\nyes: 2\nno: 3\ny: 4\nn: 5\nOn: 6\nYES: 7\ntrue: 8\n")
    assert list(y.data) == ["on", "off", "yes", "no", "y", "n", "On", "YES", "true"]
    assert y.warnings == []


@pytest.mark.parametrize("word", ["yes", "no", "on", "off", "Yes", "NO", "On", "OFF"])
def test_yes_no_on_off_values_are_strings_with_a_warning(word):
    y = load(f"flag: {word}\n")
    assert y.data == {"flag": word}
    [w] = y.warnings
    assert (w.file, w.line, w.col, w.severity) == ("t.yaml", 1, 7, "warning")
    assert w.message == (
        f"'{word}' is a YAML 1.1 boolean word: actsense reads YAML 1.2, where it is the string "
        f"'{word}' (a true/false field may still accept it); write true or false"
    )
    assert w.path == ("flag",)


def test_quoted_yes_and_y_n_values_do_not_warn():
    y = load("a: 'yes'\nb: \"on\"\naxis: y\nc: n\n")
    assert y.data == {"a": "yes", "b": "on", "axis": "y", "c": "n"}
    assert y.warnings == []


@pytest.mark.parametrize("word, value", [("true", True), ("False", False), ("TRUE", True), ("tRuE", True)])
def test_only_true_false_are_booleans(word, value):
    assert load(f"a: {word}\n").data["a"] is value


@pytest.mark.parametrize(
    "text, value",
    [
        ("1e-3", 1e-3),
        ("1E3", 1000.0),
        ("-2.5e+2", -250.0),
        (".5", 0.5),
        ("5.", 5.0),
        ("42", 42),
        ("-7", -7),
        ("+3", 3),
        ("0o17", 15),
        ("0x1F", 31),
        ("1:30", "1:30"),
        ("2024-01-01", "2024-01-01"),
        ("1_000", "1_000"),
        ("0b101", "0b101"),
        ("~", None),
        ("null", None),
        ("", None),
        ("abc", "abc"),
    ],
)
def test_yaml12_core_scalars(text, value):
    got = load(f"a: {text}\n").data["a"]
    assert got == value and type(got) is type(value)


def test_float_specials():
    d = load("a: .inf\nb: -.Inf\nc: .nan\n").data
    assert d["a"] == math.inf and d["b"] == -math.inf and math.isnan(d["c"])


def test_leading_zero_int_is_decimal_with_warning():
    y = load("a: 010\n")
    assert y.data == {"a": 10}
    assert [w.message for w in y.warnings] == ["'010' is read as the decimal integer 10; quote it if you mean a string"]


def test_explicit_tags():
    d = load("a: !!str 5\nb: !!float 1\nc: !!int '7'\nd: !!bool 'true'\ne: '1e-3'\n").data
    assert d == {"a": "5", "b": 1.0, "c": 7, "d": True, "e": "1e-3"}
    assert type(d["b"]) is float


def test_bad_and_unknown_tags_are_errors():
    e = spec_error("a: !!int x\nb: !local 1\nc: !!python/object:os.system [x]\nd: !!set {a}\n")
    assert [d.format() for d in e.diagnostics] == [
        "t.yaml:1:4: error: 'x' is not a valid !!int",
        "t.yaml:2:4: error: unsupported tag '!local'",
        "t.yaml:3:4: error: unsupported tag 'tag:yaml.org,2002:python/object:os.system'",
        "t.yaml:4:4: error: unsupported tag 'tag:yaml.org,2002:set'",
    ]


def test_resolve_plain_direct():
    assert resolve_plain("1e-3") == (0.001, None)
    assert resolve_plain("off")[1] is not None


# --- duplicate keys, structure --------------------------------------------------------


def test_duplicate_key_reported_at_second_occurrence():
    e = spec_error("""\
        a: 1
        b:
          x: 1
          y: 2
          x: 3
        a: 2
    """)
    assert [d.format() for d in e.diagnostics] == [
        "t.yaml:5:3: error: duplicate key 'x' (first at line 3)",
        "t.yaml:6:1: error: duplicate key 'a' (first at line 1)",
    ]
    assert e.diagnostics[0].path == ("b", "x")
    assert str(e).splitlines()[0] == "t.yaml:5:3: error: duplicate key 'x' (first at line 3)"


@pytest.mark.parametrize(
    "text, what",
    [
        ("- 1\n- 2\n", "found a list"),
        ("just text\n", "found a str"),
        ("", "the file is empty"),
        ("# only a comment\n", "the file is empty"),
    ],
)
def test_non_mapping_top_level(text, what):
    [d] = spec_error(text).diagnostics
    assert (d.line, d.col) == (1, 1)
    assert d.message == f"expected a mapping (key: value) at the top level; {what}"


def test_collection_as_key_is_an_error():
    [d] = spec_error("? [1, 2]\n: v\n").diagnostics
    assert (d.line, d.col) == (1, 3) and "keys must be plain names" in d.message


# --- syntax errors and unreadable files ---------------------------------------------------


def test_syntax_error_has_problem_position():
    [d] = spec_error("a: 1\nb: [1, 2\nc: 3\n").diagnostics
    assert d.severity == "error" and d.file == "t.yaml"
    assert d.message.startswith("YAML syntax: ")
    assert (d.line, d.col) == (3, 2)


def test_syntax_error_bad_indentation():
    [d] = spec_error("a:\n  b: 1\n c: 2\n").diagnostics
    assert (d.line, d.col) == (3, 2)


def test_tab_indentation_is_a_syntax_error():
    [d] = spec_error("a:\n\tb: 1\n").diagnostics
    assert d.line == 2 and d.message.startswith("YAML syntax:")


def test_two_documents_is_an_error():
    [d] = spec_error("a: 1\n---\nb: 2\n").diagnostics
    assert "single document" in d.message


def test_missing_file(tmp_path):
    with pytest.raises(ActsenseError, match="no_such.yaml: no such file"):
        load_yaml(tmp_path / "no_such.yaml")


def test_directory(tmp_path):
    with pytest.raises(ActsenseError, match="is a directory"):
        load_yaml(tmp_path)


def test_not_utf8(tmp_path):
    p = tmp_path / "latin1.yaml"
    p.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ActsenseError, match=r"latin1.yaml: not UTF-8 text \(bad byte at offset 9\)"):
        load_yaml(p)


def test_unreadable_error_is_not_a_spec_error(tmp_path):
    with pytest.raises(ActsenseError) as info:
        load_yaml(tmp_path / "x.yaml")
    assert not isinstance(info.value, SpecError)


def test_load_yaml_from_file_uses_path_as_file_name(tmp_path):
    p = tmp_path / "task.yaml"
    p.write_text("\ufeffa: 1\nb: yes\n", encoding="utf-8")  # a BOM is fine
    y = load_yaml(p)
    assert y.data == {"a": 1, "b": "yes"} and y.file == str(p)
    assert y.warnings[0].format().startswith(f"{p}:2:4: warning:")
    p.write_text("a: 1\na: 2\n")
    with pytest.raises(SpecError, match=f"{p}:2:1: error: duplicate key 'a'"):
        load_yaml(p)


# --- anchors, aliases, merge keys ---------------------------------------------------------

MERGE = """\
defaults: &d
  sigma_p: 1e-3
  particles: 100
extra: &e
  particles: 7
  seed: 1
S1:
  <<: *d
  particles: 500
S2:
  <<: [*e, *d]
S3: *d
"""


def test_anchors_aliases_and_merge():
    y = load(MERGE)
    d = y.data
    assert d["S1"] == {"sigma_p": 1e-3, "particles": 500}
    assert d["S2"] == {"particles": 7, "seed": 1, "sigma_p": 1e-3}  # earlier source wins
    assert d["S3"] == d["defaults"]
    assert d["S3"] is not d["defaults"]  # aliases are copies: overrides touch one place


def test_merge_marks():
    m = load(MERGE).marks
    assert m.key(("S1", "particles")) == (9, 3)  # the explicit key, not the merged one
    assert m.key(("S1", "sigma_p")) == (2, 3)  # merged: where the anchor defined it
    assert m.key(("S2", "particles")) == (5, 3)
    assert m.key(("S3", "sigma_p")) == (2, 3)


def test_explicit_key_overriding_merge_is_not_a_duplicate():
    assert load("b: &b {x: 1}\nc:\n  <<: *b\n  x: 2\n").data["c"] == {"x": 2}


def test_nested_merges():
    d = load("a: &a {x: 1, y: 1}\nb: &b {<<: *a, y: 2}\nc: {<<: *b}\n").data
    assert d["c"] == {"x": 1, "y": 2}


def test_bad_merge_value():
    [d] = spec_error("a:\n  <<: 5\n").diagnostics
    assert "merge key '<<' expects a mapping" in d.message and (d.line, d.col) == (2, 7)


def test_recursive_alias_is_an_error():
    [d] = spec_error("a: &x [1, *x]\n").diagnostics
    assert "recursive alias" in d.message


def test_warnings_in_aliased_nodes_reported_once():
    y = load("a: &a {f: yes}\nb: *a\nc: *a\n")
    assert len(y.warnings) == 1 and (y.warnings[0].line, y.warnings[0].col) == (1, 11)


# --- --set overrides ------------------------------------------------------------------------


def test_override_parses_value_as_yaml():
    y = load(MARKED)
    apply_overrides(
        y.data,
        y.marks,
        [
            "subtasks.S1.particles=5000",
            "subtasks.S1.inference.sigma_p=1e-3",
            "name=on",
            "subtasks.S1.flag=true",
            "subtasks.S1.list=[1, 2]",
        ],
    )
    s1 = y.data["subtasks"]["S1"]
    assert s1["particles"] == 5000 and type(s1["particles"]) is int
    assert s1["inference"]["sigma_p"] == 1e-3
    assert y.data["name"] == "on" and s1["flag"] is True and s1["list"] == [1, 2]


def test_override_marks_its_origin():
    y = load(MARKED)
    apply_overrides(y.data, y.marks, ["subtasks.S1.inference={sigma_p: -1, extra: {a: 1}}"])
    m = y.marks
    origin = "<--set subtasks.S1.inference>"
    assert m.locate(("subtasks", "S1", "inference", "sigma_p")) == (origin, 1, 1)
    assert m.locate(("subtasks", "S1", "inference", "extra", "a", "deeper")) == (origin, 1, 1)
    assert m.origin(("subtasks", "S1", "inference")) == origin
    assert m.origin(("subtasks", "S1")) == "t.yaml"  # untouched parent keeps its file mark
    assert m.locate(("subtasks", "S1")) == ("t.yaml", 3, 3)


def test_override_creates_missing_dicts_and_replaces_null():
    y = load("a:\n  b:\n")
    apply_overrides(y.data, y.marks, ["a.b.c.d=1", "x.y=2"])
    assert y.data == {"a": {"b": {"c": {"d": 1}}}, "x": {"y": 2}}
    assert y.marks.locate(("x", "y")) == ("<--set x.y>", 1, 1)
    assert y.marks.locate(("a", "b", "c")) == ("<--set a.b.c.d>", 1, 1)


def test_override_list_indices():
    y = load("probes: [a, b]\n")
    apply_overrides(y.data, y.marks, ["probes.1=c", "probes.2=d"])
    assert y.data["probes"] == ["a", "c", "d"]
    assert y.marks.locate(("probes", 1)) == ("<--set probes.1>", 1, 1)
    assert y.marks.locate(("probes", 0)) == ("t.yaml", 1, 10)


@pytest.mark.parametrize(
    "item, match",
    [
        ("subtasks.S1.particles", r"expected dotted\.path=value"),
        ("=5", "empty part"),
        ("a..b=1", "empty part"),
        ("probes.x=1", "is a list; 'x' is not an index"),
        ("probes.5=1", "index 5 out of range for probes"),
        ("name.first=1", "'name' is a str, not a mapping or list"),
    ],
)
def test_bad_overrides(item, match):
    y = load("name: n\nprobes: [a]\n")
    with pytest.raises(ActsenseError, match=match):
        apply_overrides(y.data, y.marks, [item])


def test_override_with_bad_yaml_is_a_spec_error():
    y = load("a: 1\n")
    with pytest.raises(SpecError) as info:
        apply_overrides(y.data, y.marks, ["a=[1"])
    assert info.value.diagnostics[0].file == "<--set a>"


def test_override_warnings():
    y = load("a: 1\n")
    warnings = []
    apply_overrides(y.data, y.marks, ["b.c=yes"], warnings)
    [w] = warnings
    assert w.format() == (
        "<--set b.c>:1:1: warning: 'yes' is a YAML 1.1 boolean word: actsense reads YAML 1.2, "
        "where it is the string 'yes' (a true/false field may still accept it); write true or false"
    )
    assert w.path == ("b", "c")


def test_override_value_may_contain_equals():
    y = load("a: 1\n")
    apply_overrides(y.data, y.marks, ["a=x=y"])
    assert y.data["a"] == "x=y"

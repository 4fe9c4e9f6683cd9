"""Load YAML task files with line marks, YAML 1.2 scalars and `--set` overrides.

PyYAML only composes the node tree (it keeps marks); this module builds the Python data
itself, so that:

* plain scalars follow the YAML 1.2 core schema: `1e-3` is a float, `010` is 10,
  `1:30` and `2024-01-01` are strings, only `true`/`false` (any case) are booleans;
* `yes`/`no`/`on`/`off` stay strings (with a warning when used as a value);
* mapping keys written as plain scalars are always strings (`on: contact` has key "on");
* duplicate keys, unknown tags and recursive aliases are error diagnostics;
* anchors, aliases and merge keys (`<<`) work; aliased values are copies, not shared;
* every node gets marks: path tuple (`("subtasks", "S1", "probes", 0)`) -> 1-based
  (line, col) of its key and of its value;
* loading is bounded (hostile input): a file larger than `MAX_FILE_BYTES`, data nested deeper
  than `MAX_DEPTH`, or more than `MAX_NODES` values once aliases and merges are expanded (an
  "alias bomb": nine levels of ten aliases is 10^9 values in under 1 KB) are errors at the line
  where the limit is crossed, found while building, before any memory is spent on the excess.
"""

from __future__ import annotations

import dataclasses
import math
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from actsense.engine.spec.diagnostics import Diagnostic, did_you_mean, sort_diagnostics
from actsense.engine.errors import ActsenseError, SpecError

Pos = tuple[int, int]

#: a task file larger than this is refused (bundled tasks are 2-4 KB)
MAX_FILE_BYTES = 256 * 1024
#: mapping/list nesting deeper than this is refused (task files nest about 8 deep)
MAX_DEPTH = 64
#: values built from one document, aliases and merge keys expanded (bundled tasks: 100-300;
#: building costs a few microseconds a value, so the limit also bounds the load time to a
#: fraction of a second)
MAX_NODES = 20_000


class _LimitExceeded(Exception):
    """Raised inside the builder when a limit is crossed; turned into a SpecError."""

    def __init__(self, message: str, path: tuple, node: Node | None = None):
        super().__init__(message)
        self.message, self.path, self.node = message, path, node


# --- marks ------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Mark:
    key: Pos | None  # position of the key (None for list items and the root)
    value: Pos  # position of the value
    block: bool  # value is a block mapping/sequence (its "value" mark is its first child)
    origin: str | None = None  # file it came from when not the main one (e.g. `<--set a.b>`)


class Marks:
    """Where each data path was written: `key(path)`, `value(path)`, `locate(path)`."""

    def __init__(self, file: str):
        self.file = file
        self._marks: dict[tuple, _Mark] = {}

    def __contains__(self, path: tuple) -> bool:
        return tuple(path) in self._marks

    def __len__(self) -> int:
        return len(self._marks)

    def paths(self) -> Iterator[tuple]:
        return iter(self._marks)

    def key(self, path: tuple) -> Pos | None:
        """1-based (line, col) of the key of the mapping entry at `path`, or None."""
        m = self._marks.get(tuple(path))
        return m.key if m else None

    def value(self, path: tuple) -> Pos | None:
        """1-based (line, col) where the value at `path` starts, or None."""
        m = self._marks.get(tuple(path))
        return m.value if m else None

    def origin(self, path: tuple) -> str | None:
        """File the value at `path` came from (`self.file` or `<--set ...>`), None if unknown."""
        m = self._marks.get(tuple(path))
        return None if m is None else (m.origin or self.file)

    def locate(self, path: tuple, which: str = "auto") -> tuple[str, int, int]:
        """(file, line, col) for `path`, walking up to the nearest marked ancestor.

        `which`: "key", "value", or "auto" (the value if `path` itself is marked and is a
        scalar or flow collection, else the key). Unknown everywhere: (file, 1, 1).
        """
        path = tuple(path)
        for n in range(len(path), -1, -1):
            m = self._marks.get(path[:n])
            if m is None:
                continue
            exact = n == len(path)
            if which == "value" or (which == "auto" and exact and not m.block) or m.key is None:
                pos = m.value
            else:
                pos = m.key
            return (m.origin or self.file, *pos)
        return (self.file, 1, 1)

    def set(self, path: tuple, key: Pos | None, value: Pos, block: bool = False, origin: str | None = None) -> None:
        self._marks[tuple(path)] = _Mark(key, value, block, origin)

    def drop(self, path: tuple) -> None:
        """Forget the marks of `path` and everything under it."""
        path = tuple(path)
        n = len(path)
        for p in [p for p in self._marks if p[:n] == path]:
            del self._marks[p]


@dataclass
class LoadedYaml:
    data: dict
    marks: Marks
    file: str
    warnings: list[Diagnostic] = field(default_factory=list)


# --- scalars (YAML 1.2 core schema) -----------------------------------------------------

_PLAIN = "?plain"  # tag given to untagged plain scalars, resolved here rather than by PyYAML
_T = "tag:yaml.org,2002:"

_NULL = re.compile(r"^(?:null|Null|NULL|~|)$")
_BOOL = re.compile(r"^(?:true|false)$", re.I)
_INT10 = re.compile(r"^[-+]?[0-9]+$")
_INT8 = re.compile(r"^0o[0-7]+$")
_INT16 = re.compile(r"^0x[0-9a-fA-F]+$")
_FLOAT = re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$")
_INF = re.compile(r"^[-+]?\.(?:inf|Inf|INF)$")
_NAN = re.compile(r"^\.(?:nan|NaN|NAN)$")
_YAML11_BOOL = re.compile(r"^(?:yes|no|on|off)$", re.I)


def resolve_plain(text: str) -> tuple[Any, str | None]:
    """Value of an untagged plain scalar under the YAML 1.2 core schema, plus a warning."""
    if _NULL.match(text):
        return None, None
    if _BOOL.match(text):
        return text.lower() == "true", None
    if _INT10.match(text):
        value = int(text)
        digits = text.lstrip("+-")
        if len(digits) > 1 and digits.startswith("0"):
            return value, (f"'{text}' is read as the decimal integer {value}; quote it if you mean a string")
        return value, None
    if _INT8.match(text):
        return int(text[2:], 8), None
    if _INT16.match(text):
        return int(text[2:], 16), None
    if _FLOAT.match(text):
        return float(text), None
    if _INF.match(text):
        return (-math.inf if text.startswith("-") else math.inf), None
    if _NAN.match(text):
        return math.nan, None
    if _YAML11_BOOL.match(text):
        return text, (
            f"'{text}' is a YAML 1.1 boolean word: actsense reads YAML 1.2, where it is the string "
            f"'{text}' (a true/false field may still accept it); write true or false"
        )
    return text, None


def _tagged_scalar(tag: str, text: str) -> Any:
    """Value of a scalar with an explicit standard tag; ValueError if it does not fit."""
    if tag == _T + "str":
        return text
    if tag == _T + "null":
        if not _NULL.match(text):
            raise ValueError(f"'{text}' is not a null")
        return None
    if tag == _T + "bool":
        if not _BOOL.match(text):
            raise ValueError(f"'{text}' is not a boolean (write true or false)")
        return text.lower() == "true"
    value, _ = resolve_plain(text)
    if tag == _T + "int" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if tag == _T + "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise ValueError(f"'{text}' is not a valid !!{tag[len(_T) :]}")


# --- loader -----------------------------------------------------------------------------

_Base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_Base):  # type: ignore[misc, valid-type]
    """Composes nodes only; untagged plain scalars get the `_PLAIN` tag."""

    def resolve(self, kind, value, implicit):
        if kind is ScalarNode and implicit[0]:
            return _PLAIN
        return super().resolve(kind, value, implicit)


def _pos(node: Node) -> Pos:
    return (node.start_mark.line + 1, node.start_mark.column + 1)


def _is_block(node: Node) -> bool:
    return isinstance(node, (MappingNode, SequenceNode)) and not node.flow_style


class _Builder:
    """Builds Python data and marks from a node tree, collecting diagnostics."""

    def __init__(self, file: str, marks: Marks, origin: str | None = None):
        self.file = file
        self.marks = marks
        self.origin = origin  # stored in marks when not the main file
        self.diagnostics: list[Diagnostic] = []
        self._active: set[int] = set()  # nodes being built (recursive alias detection)
        self._built: set[int] = set()  # nodes built once: building one again expands an alias
        self._alias_path: tuple | None = None  # path of the outermost alias being expanded
        self.count = 0  # values built so far, aliases expanded (bounded by MAX_NODES)

    def _tick(self, path: tuple, node: Node, n: int = 1) -> None:
        """Count `n` more values; stop at MAX_NODES or MAX_DEPTH (before the work is done)."""
        self.count += n
        if self.count > MAX_NODES:
            where = self._alias_path if self._alias_path is not None else path
            raise _LimitExceeded(
                f"more than {MAX_NODES:,} values once aliases and merge keys are expanded (an alias bomb?); "
                f"the expansion crosses the limit here (an alias copies its anchor's whole value)",
                where,
            )
        if len(path) > MAX_DEPTH:
            raise _LimitExceeded(
                f"nested more than {MAX_DEPTH} levels deep (mappings and lists inside each other)", path, node
            )

    def _diag(self, node: Node | Pos, severity: str, message: str, path: tuple) -> None:
        line, col = node if isinstance(node, tuple) else _pos(node)
        self.diagnostics.append(Diagnostic(self.file, line, col, severity, message, path))

    def build(self, node: Node, path: tuple = (), key: Pos | None = None) -> Any:
        self.marks.set(path, key, _pos(node), _is_block(node), self.origin)
        self._tick(path, node)
        if id(node) in self._active:
            self._diag(node, "error", "recursive alias (an anchor used inside itself)", path)
            return None
        outer_alias = self._alias_path
        if id(node) in self._built and outer_alias is None and not isinstance(node, ScalarNode):
            self._alias_path = path  # the outermost expansion of an already-built collection
        self._built.add(id(node))
        self._active.add(id(node))
        try:
            if isinstance(node, MappingNode):
                return self._mapping(node, path)
            if isinstance(node, SequenceNode):
                if node.tag not in (_T + "seq",):
                    self._diag(node, "error", f"unsupported tag '{node.tag}'", path)
                return [self.build(item, (*path, i)) for i, item in enumerate(node.value)]
            return self._scalar(node, path, as_key=False)
        finally:
            self._active.discard(id(node))
            self._alias_path = outer_alias

    def _scalar(self, node: ScalarNode, path: tuple, as_key: bool) -> Any:
        if node.tag == _PLAIN:
            if as_key:
                return node.value
            value, warning = resolve_plain(node.value)
            if warning:
                self._diag(node, "warning", warning, path)
            return value
        if not node.tag.startswith(_T) or node.tag[len(_T) :] not in ("str", "int", "float", "bool", "null"):
            self._diag(node, "error", f"unsupported tag '{node.tag}'", path)
            return node.value
        try:
            return _tagged_scalar(node.tag, node.value)
        except ValueError as e:
            self._diag(node, "error", str(e), path)
            return node.value

    def _mapping(self, node: MappingNode, path: tuple) -> dict:
        if node.tag != _T + "map":
            self._diag(node, "error", f"unsupported tag '{node.tag}'", path)
        result: dict = {}
        # Merged entries first (later sources first, so earlier ones win), explicit ones after.
        merges = [v for k, v in node.value if self._is_merge(k)]
        for value_node in merges:
            for source in reversed(self._merge_sources(value_node, path)):
                self._put_all(result, self._merged_pairs(source, path), path, duplicates=False)
        self._put_all(result, [(k, v) for k, v in node.value if not self._is_merge(k)], path, duplicates=True)
        return result

    def _put_all(self, result: dict, pairs, path: tuple, duplicates: bool) -> None:
        first: dict[Any, int] = {}
        for key_node, value_node in pairs:
            if not isinstance(key_node, ScalarNode):
                self._diag(key_node, "error", "mapping keys must be plain names, not collections", path)
                continue
            key = self._scalar(key_node, (*path, key_node.value), as_key=True)
            if duplicates and key in first:
                self._diag(key_node, "error", f"duplicate key '{key}' (first at line {first[key]})", (*path, key))
                continue
            first[key] = key_node.start_mark.line + 1
            if key in result:
                self.marks.drop((*path, key))
            result[key] = self.build(value_node, (*path, key), _pos(key_node))

    @staticmethod
    def _is_merge(key_node: Node) -> bool:
        return isinstance(key_node, ScalarNode) and (
            (key_node.tag == _PLAIN and key_node.value == "<<") or key_node.tag == _T + "merge"
        )

    def _merge_sources(self, value_node: Node, path: tuple) -> list[MappingNode]:
        if isinstance(value_node, MappingNode):
            return [value_node]
        if isinstance(value_node, SequenceNode) and all(isinstance(v, MappingNode) for v in value_node.value):
            return list(value_node.value)
        self._diag(value_node, "error", "merge key '<<' expects a mapping or a list of mappings", path)
        return []

    def _merged_pairs(self, source: MappingNode, path: tuple, depth: int = 0) -> list[tuple[Node, Node]]:
        """A merge source's own pairs, with its nested merges flattened (its own keys win).

        Counts the pairs it gathers against MAX_NODES and its own nesting against MAX_DEPTH, so
        merges of merges of the same anchors cannot multiply without bound."""
        if id(source) in self._active:
            self._diag(source, "error", "recursive alias (an anchor used inside itself)", ())
            return []
        self._tick(path, source, len(source.value))
        if depth > MAX_DEPTH:
            raise _LimitExceeded(f"merge keys ('<<') nested more than {MAX_DEPTH} levels deep", path)
        self._active.add(id(source))
        try:
            pairs: list = []
            for k, v in source.value:
                if self._is_merge(k):
                    for sub in self._merge_sources(v, ()):
                        pairs = self._merged_pairs(sub, path, depth + 1) + pairs
            own = [(k, v) for k, v in source.value if not self._is_merge(k)]
            return pairs + own
        finally:
            self._active.discard(id(source))


def _compose(text: str, file: str) -> Node | None:
    loader = _Loader(text)
    try:
        return loader.get_single_node()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark else (1, 1)
        problem = e.problem or "invalid YAML"
        if e.context:
            cm = e.context_mark
            at = f" at line {cm.line + 1}, column {cm.column + 1}" if cm and cm is not mark else ""
            problem = f"{problem} ({e.context}{at})"
        raise SpecError([Diagnostic(file, line, col, "error", f"YAML syntax: {problem}")]) from None
    except yaml.YAMLError as e:
        raise SpecError([Diagnostic(file, 1, 1, "error", f"YAML: {e}")]) from None
    except RecursionError:  # the pure-Python composer recurses per level (libyaml stops at 1000)
        raise SpecError(
            [
                Diagnostic(
                    file,
                    1,
                    1,
                    "error",
                    f"nested more than {MAX_DEPTH} levels deep (mappings and lists inside each other)",
                )
            ]
        ) from None
    finally:
        loader.dispose()


def _position_of(text: str, offset: int) -> Pos:
    """1-based (line, col) of character `offset` of `text`."""
    line = text.count("\n", 0, offset) + 1
    return line, offset - (text.rfind("\n", 0, offset) + 1) + 1


def _check_size(text: str, file: str) -> None:
    if len(text) > MAX_FILE_BYTES:
        line, col = _position_of(text, MAX_FILE_BYTES)
        raise SpecError(
            [
                Diagnostic(
                    file,
                    line,
                    col,
                    "error",
                    f"the file is larger than {MAX_FILE_BYTES:,} "
                    "bytes (the limit for a task file); it crosses the limit here",
                )
            ]
        )


def _build_text(text: str, file: str, marks: Marks, origin: str | None = None) -> tuple[Any, list[Diagnostic]]:
    """Compose and build `text`, recording marks; syntax errors and crossed limits raise SpecError."""
    _check_size(text, file)
    node = _compose(text, file)
    if node is None:
        return None, []
    builder = _Builder(file, marks, origin)
    try:
        data = builder.build(node)
    except _LimitExceeded as exc:
        if exc.node is not None:
            line, col = _pos(exc.node)
        else:  # the key under which the alias is used (an alias node keeps only its anchor's marks)
            keyed = [marks.key(exc.path[:n]) for n in range(len(exc.path), 0, -1)]
            line, col = next((k for k in keyed if k is not None), (1, 1))
        raise SpecError([Diagnostic(file, line, col, "error", exc.message, exc.path)]) from None
    return data, sort_diagnostics(builder.diagnostics)


def load_yaml_text(text: str, file: str = "<string>") -> LoadedYaml:
    """Parse YAML text whose top level must be a mapping; SpecError on any error."""
    marks = Marks(file)
    data, diagnostics = _build_text(text, file, marks)
    if not isinstance(data, dict):
        what = "the file is empty" if data is None else f"found a {type(data).__name__}"
        diagnostics.insert(
            0, Diagnostic(file, 1, 1, "error", f"expected a mapping (key: value) at the top level; {what}")
        )
    if any(d.severity == "error" for d in diagnostics):
        raise SpecError(diagnostics)
    return LoadedYaml(data, marks, file, diagnostics)


def read_text(path: str | Path) -> str:
    """A file's UTF-8 text; ActsenseError naming the file if it cannot be read."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError
        if not stat.S_ISREG(mode):  # a FIFO or a device would block or never end
            raise ActsenseError(f"{path}: not a regular file")
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 4)  # bounded: /dev/zero or a huge file cannot fill memory
            more = bool(f.read(1))
    except FileNotFoundError:
        raise ActsenseError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ActsenseError(f"{path}: is a directory, not a YAML file") from None
    except OSError as e:
        raise ActsenseError(f"{path}: cannot read ({e.strerror or e})") from None
    if more or len(raw) > MAX_FILE_BYTES:
        text = raw[:MAX_FILE_BYTES].decode("utf-8", errors="replace")
        line, col = _position_of(text, len(text))
        raise SpecError(
            [
                Diagnostic(
                    str(path),
                    line,
                    col,
                    "error",
                    f"the file is larger than {MAX_FILE_BYTES:,} "
                    "bytes (the limit for a task file); it crosses the limit here",
                )
            ]
        )
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ActsenseError(f"{path}: not UTF-8 text (bad byte at offset {e.start})") from None


def load_yaml(path: str | Path) -> LoadedYaml:
    """Load a YAML task file with marks. ActsenseError if unreadable, SpecError if invalid."""
    return load_yaml_text(read_text(path), file=str(path))


# --- --set overrides --------------------------------------------------------------------


def _split_override(item: str) -> tuple[list[str], str]:
    if "=" not in item:
        raise ActsenseError(f"--set {item!r}: expected dotted.path=value, e.g. subtasks.S1.particles=5000")
    key, value = item.split("=", 1)
    key = key.strip()
    segments = key.split(".")
    if not key or any(not s for s in segments):
        raise ActsenseError(f"--set {item!r}: bad path {key!r} (empty part)")
    if len(segments) > MAX_DEPTH:
        raise ActsenseError(f"--set {item[:80]!r}...: the path has {len(segments)} parts; at most {MAX_DEPTH}")
    return segments, value


#: The task file's mappings of entries the user names (spaces, subtasks and policies, at the top
#: level and in a nested graph: the spec's ``dict[str, ...]`` fields). `--set` may add a whole
#: entry (``subtasks.S9={...}``) but not reach into one that does not exist: that is a typo.
NAMED_ENTRIES = frozenset({"spaces", "subtasks", "policies"})


def _unknown_entry(item: str, segments: list[str], known: list[str]) -> str:
    where, name = ".".join(segments[:-1]), segments[-1]
    hint = did_you_mean(name, known)
    return (
        f"--set {item!r}: there is no {where} entry '{name}'"
        + (f"; did you mean '{hint}'?" if hint else "")
        + f" (known: {', '.join(known) or 'none'})"
    )


def apply_overrides(data: dict, marks: Marks, overrides: list[str], warnings: list[Diagnostic] | None = None) -> dict:
    """Apply `--set dotted.path=value` items to `data` and `marks`, in place; return `data`.

    The value is parsed as YAML by the same loader (`particles=5000` is an int). Missing
    (or null) intermediate mappings are created, except an entry of a named mapping
    (``NAMED_ENTRIES``: `subtasks.S9.particles` when there is no S9 is refused, naming the known
    ones); digit segments index lists (index == length appends). Set values are marked with the origin `<--set dotted.path>` at 1:1.
    Warnings from parsing values are appended to `warnings` if given.
    ActsenseError on a malformed item or a path that cannot be set; SpecError on bad YAML.
    """
    for item in overrides:
        segments, text = _split_override(item)
        origin = f"<--set {'.'.join(segments)}>"
        fragment = Marks(origin)
        value, diagnostics = _build_text(text, origin, fragment, origin)
        if any(d.severity == "error" for d in diagnostics):
            raise SpecError(diagnostics)

        cur: Any = data
        path: tuple = ()
        for i, seg in enumerate(segments):
            last = i == len(segments) - 1
            where = ".".join(segments[:i]) or "the top level"
            if isinstance(cur, dict):
                key: Any = seg
                if not last and key not in cur and path and path[-1] in NAMED_ENTRIES:
                    raise ActsenseError(_unknown_entry(item, segments[: i + 1], list(cur)))
                if not last and not isinstance(cur.get(key), (dict, list)):
                    if cur.get(key) is not None:
                        raise ActsenseError(
                            f"--set {item!r}: '{'.'.join(segments[: i + 1])}' is a "
                            f"{type(cur[key]).__name__}, not a mapping or list"
                        )
                    cur[key] = {}
                    marks.drop((*path, key))
                    marks.set((*path, key), (1, 1), (1, 1), False, origin)
            elif isinstance(cur, list):
                if not seg.isdigit():
                    raise ActsenseError(f"--set {item!r}: {where} is a list; '{seg}' is not an index")
                key = int(seg)
                if key > len(cur) or (key == len(cur) and not last):
                    raise ActsenseError(f"--set {item!r}: index {key} out of range for {where} (length {len(cur)})")
            else:
                raise ActsenseError(f"--set {item!r}: {where} is a {type(cur).__name__}, not a mapping or list")
            if last:
                if isinstance(cur, list) and key == len(cur):
                    cur.append(value)
                else:
                    cur[key] = value
                full = (*path, key)
                marks.drop(full)
                for p in fragment.paths():
                    marks.set((*full, *p), (1, 1), (1, 1), False, origin)
            else:
                cur = cur[key]
            path = (*path, key)
        if warnings is not None:
            warnings.extend(dataclasses.replace(d, path=(*path, *d.path)) for d in diagnostics)
    return data

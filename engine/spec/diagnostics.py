"""Diagnostics: `file:line:col: severity: message`, did-you-mean, pydantic error mapping.

`pydantic_errors_to_diagnostics` turns a `pydantic.ValidationError` raised while
validating YAML data into diagnostics placed at the YAML line/column (via `Marks`
from `yamlio`), naming the dotted field path and suggesting near key names.
"""

from __future__ import annotations

import difflib
import types
import typing
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Iterable, Literal

import pydantic
from pydantic.fields import FieldInfo

if TYPE_CHECKING:
    from actsense.engine.spec.yamlio import Marks

Severity = Literal["error", "warning"]


@dataclass(frozen=True)
class Diagnostic:
    """One problem at a place. `line` and `col` are 1-based; `path` is the data path."""

    file: str
    line: int
    col: int
    severity: Severity
    message: str
    path: tuple = ()

    def format(self) -> str:
        return f"{self.file}:{self.line}:{self.col}: {self.severity}: {self.message}"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["path"] = list(self.path)
        return d

    def __str__(self) -> str:
        return self.format()


def format_path(path: Iterable) -> str:
    """`("subtasks", "S1", "probes", 0)` -> `"subtasks.S1.probes.0"` (the `--set` syntax)."""
    return ".".join(str(p) for p in path)


def did_you_mean(name: str, choices: Iterable[str], cutoff: float = 0.6) -> str | None:
    """The choice closest to `name` (case-insensitive match first), or None if none is close."""
    choices = [str(c) for c in choices]
    lowered = {c.lower(): c for c in choices}
    if str(name).lower() in lowered and lowered[str(name).lower()] != name:
        return lowered[str(name).lower()]
    close = difflib.get_close_matches(str(name), choices, n=1, cutoff=cutoff)
    return close[0] if close else None


def sort_diagnostics(diagnostics: Iterable[Diagnostic]) -> list[Diagnostic]:
    """Deduplicated, ordered by file, line, column (errors before warnings at one place)."""
    unique: dict = {}
    for d in diagnostics:
        unique.setdefault((d.file, d.line, d.col, d.severity, d.message), d)
    return sorted(unique.values(), key=lambda d: (d.file, d.line, d.col, d.severity != "error"))


# --- following a pydantic `loc` through the model's annotations -----------------------

_NONE = type(None)


def _unwrap(tp: Any) -> tuple[Any, Any]:
    """Strip Annotated/Optional; return (type, discriminator or None)."""
    disc = None
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            for meta in tp.__metadata__:
                if isinstance(meta, FieldInfo) and meta.discriminator is not None:
                    disc = meta.discriminator
                elif isinstance(meta, pydantic.Discriminator):
                    disc = meta
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(tp) if a is not _NONE]
            if len(members) == 1:
                tp = members[0]
            else:
                return tp, disc
        else:
            return tp, disc


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, pydantic.BaseModel)


def _model_keys(model: type[pydantic.BaseModel]) -> list[str]:
    """Keys a model accepts in YAML: field names and string aliases."""
    keys = []
    for name, field in model.model_fields.items():
        alias = field.validation_alias if isinstance(field.validation_alias, str) else None
        for k in (field.alias, alias, name):
            if k and k not in keys:
                keys.append(k)
    return keys


def _model_field(model: type[pydantic.BaseModel], key: str) -> FieldInfo | None:
    for name, field in model.model_fields.items():
        if key in (name, field.alias, field.validation_alias):
            return field
    return None


def _field_type(field: FieldInfo) -> Any:
    """The field's annotation, re-wrapped with its discriminator if it has one."""
    if field.discriminator is not None:
        return typing.Annotated[field.annotation, pydantic.Field(discriminator=field.discriminator)]
    discs = [m for m in field.metadata if isinstance(m, (pydantic.Discriminator, pydantic.Tag))]
    if discs:
        return typing.Annotated[(field.annotation, *discs)]
    return field.annotation


def _member_tags(member: Any, disc: Any) -> list[str]:
    """Tags a discriminated-union member answers to."""
    if typing.get_origin(member) is typing.Annotated:
        tags = [m.tag for m in member.__metadata__ if isinstance(m, pydantic.Tag)]
        if tags:
            return tags
        member = typing.get_args(member)[0]
    if isinstance(disc, str) and _is_model(member):
        field = _model_field(member, disc)
        if field is not None and typing.get_origin(field.annotation) is Literal:
            return [str(v) for v in typing.get_args(field.annotation)]
    return []


def _pick_member(union: Any, disc: Any, seg: Any) -> Any:
    """The union member a loc segment (tag value or type name) designates, or None."""
    for member in typing.get_args(union):
        if disc is not None:
            if str(seg) in _member_tags(member, disc):
                return member
        else:
            bare = _unwrap(member)[0]
            name = getattr(bare, "__name__", None)
            if seg in (name, repr(bare), str(bare)):
                return member
    return None


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def _is_container(tp: Any) -> bool:
    origin = typing.get_origin(tp)
    return origin in (dict, typing.Mapping, list, set, frozenset, typing.Sequence, tuple) or tp in (dict, list, set)


def _item_type(tp: Any, seg: Any) -> Any:
    """The type of item ``seg`` of a dict, list, set or tuple type (None when unknown)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (dict, typing.Mapping) or tp is dict:
        return args[1] if len(args) == 2 else None
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        return args[seg] if isinstance(seg, int) and seg < len(args) else None
    return args[0] if args else None


@dataclass
class _Resolved:
    path: tuple  # loc without union-tag segments: real keys / indices of the YAML
    owner: Any  # model class owning the last path segment, if known
    union: Any = None  # (union type, discriminator) at `path`, if it is a discriminated union


def _resolve_loc(loc: tuple, model: Any, marks: Marks, missing: bool = False) -> _Resolved:
    """Drop union-tag segments from `loc`, following the model's annotations.

    Where the type is unknown (no model, or a type we cannot follow), a segment that is not
    a real YAML child (no mark) is taken to be a union tag, except the last one of a
    `missing` error (the missing key).
    """
    path: list = []
    tp = model
    owner = None
    disc = None
    i = 0
    while i < len(loc):
        seg = loc[i]
        tp, disc = _unwrap(tp) if tp is not None else (None, None)
        if tp is not None and _is_union(tp):
            tp = _pick_member(tp, disc, seg)
            disc = None
            i += 1
            continue
        if disc is not None and _is_model(tp) and isinstance(seg, str) and len(loc) > i + 1 and loc[i + 1] == seg:
            # a one-member tagged union: pydantic puts the tag in loc before the member's field
            disc = None
            i += 1
            continue
        if _is_model(tp):
            owner = tp
            field = _model_field(tp, seg) if isinstance(seg, str) else None
            tp = _field_type(field) if field is not None else None
        elif _is_container(tp):
            tp, owner = _item_type(tp, seg), None
        else:
            # Unknown type: use the YAML itself to tell real keys from union tags.
            owner = None
            keep_missing = missing and i == len(loc) - 1
            if tp is None and not keep_missing and (*path, seg) not in marks:
                i += 1
                continue
            tp = None
        path.append(seg)
        i += 1
    union = None
    if tp is not None:
        tp, disc = _unwrap(tp)
        if _is_union(tp) and disc is not None:
            union = (tp, disc)
    return _Resolved(tuple(path), owner, union)


# --- messages ---------------------------------------------------------------------------


def _prefix(path: tuple) -> str:
    return f"{format_path(path)}: " if path else ""


def _strip_quotes(s: str) -> str:
    return s.strip().strip("'\"")


def _extra_forbidden(err: dict, r: _Resolved) -> tuple[str, tuple, str]:
    key, parent = r.path[-1], r.path[:-1]
    text = f"{_prefix(parent)}unknown key '{key}'"
    if _is_model(r.owner):
        allowed = _model_keys(r.owner)
        near = did_you_mean(str(key), allowed)
        if near:
            text += f" (did you mean '{near}'?)"
        elif allowed:
            text += f"; allowed keys: {', '.join(allowed)}"
    return text, r.path, "key"


def _missing(err: dict, r: _Resolved) -> tuple[str, tuple, str]:
    return f"{_prefix(r.path[:-1])}missing required key '{r.path[-1]}'", r.path[:-1], "key"


def _union_tag_invalid(err: dict, r: _Resolved) -> tuple[str, tuple, str]:
    ctx = err.get("ctx") or {}
    disc = _strip_quotes(str(ctx.get("discriminator", "")))
    tag = str(ctx.get("tag", ""))
    expected = [_strip_quotes(t) for t in str(ctx.get("expected_tags", "")).split(",") if t.strip()]
    text = f"{_prefix(r.path)}unknown {disc} '{tag}'" + _near(tag, expected)
    if expected:
        text += f"; expected one of: {', '.join(expected)}"
    return text, (*r.path, disc), "value"


def _unknown_choice(err: dict, r: _Resolved) -> tuple[str, tuple, str]:
    path = r.path
    expected = [t.strip() for t in str((err.get("ctx") or {}).get("expected", "")).split(",") if t.strip()]
    value = err.get("input")
    if isinstance(value, dict) and len(value) == 1:
        value = next(iter(value))
    if not isinstance(value, str):
        return f"{_prefix(path)}{err['msg']}", path, "auto"
    text = f"{_prefix(path)}{err['msg'].split(';')[0]} '{value}'" + _near(value, expected)
    where = (*path, value) if isinstance(err.get("input"), dict) else path
    return f"{text}; expected one of: {', '.join(expected)}", where, "key" if where != path else "value"


def _union_tag_not_found(err: dict, r: _Resolved) -> tuple[str, tuple, str]:
    disc = _strip_quotes(str((err.get("ctx") or {}).get("discriminator", "")))
    text = f"{_prefix(r.path)}missing key '{disc}'"
    if r.union is not None:
        union, d = r.union
        tags = [t for m in typing.get_args(union) for t in _member_tags(m, d)]
        if tags:
            text += f" (one of: {', '.join(tags)})"
    return text, r.path, "key"


def _near(name: str, choices: list[str]) -> str:
    near = did_you_mean(name, choices)
    return f" (did you mean '{near}'?)" if near else ""


#: pydantic error type -> message maker (message, path to place it at, which mark)
_MESSAGES = {
    "extra_forbidden": _extra_forbidden,
    "missing": _missing,
    "union_tag_invalid": _union_tag_invalid,
    "unknown_choice": _unknown_choice,
    "union_tag_not_found": _union_tag_not_found,
}


def _message(err: dict, r: _Resolved) -> tuple[str, tuple, str]:
    """(message, path to place it at, which mark: 'key' | 'value' | 'auto')."""
    etype, msg = err["type"], err["msg"]
    make = _MESSAGES.get(etype)
    if make is not None and (r.path or etype not in ("extra_forbidden", "missing")):
        return make(err, r)
    for lead in ("Value error, ", "Assertion failed, "):
        if msg.startswith(lead):
            msg = msg[len(lead) :]
    return f"{_prefix(r.path)}{msg}", r.path, "auto"


def pydantic_errors_to_diagnostics(
    exc: pydantic.ValidationError,
    marks: Marks,
    file: str | None = None,
    model: type[pydantic.BaseModel] | None = None,
) -> list[Diagnostic]:
    """Map every error of `exc` to a Diagnostic at the nearest marked YAML position.

    `model` is the class that was validated; with it, union-tag segments of `loc` are
    dropped exactly and unknown keys get a did-you-mean from the sub-model's fields.
    `file` defaults to `marks.file`; values set by `--set` report `<--set dotted.path>`.
    """
    out = []
    for err in exc.errors(include_url=False):
        r = _resolve_loc(tuple(err["loc"]), model, marks, missing=err["type"] == "missing")
        message, at_path, which = _message(err, r)
        where, line, col = marks.locate(at_path, which)
        if file is not None and where == marks.file:
            where = file
        out.append(Diagnostic(where, line, col, "error", message, r.path))
    return sort_diagnostics(out)

"""Configuration keys declared once: the reader, the unknown-key check, the typed record, the
defaults other modules use and the docs table are all made from the same declaration.

    TELEMETRY = Group("TelemetryConfig", "telemetry", (
        Key.string("source", "attitude_position", choices=("attitude_position", "odometry"), doc="..."),
        Key.number("rate_hz", 250.0, ge=10.0, le=1000.0, doc="asked for with SET_MESSAGE_INTERVAL"),
    ), checks=(rate_check,))
    TelemetryConfig = TELEMETRY.record       # a frozen dataclass, one field per key
    cfg = TELEMETRY.read(Section(data, path, "telemetry"))

A key is one line: its path inside the group's section ("takeoff.height_m" reads the
`height_m` key of the `takeoff` sub-section), its kind, default, bounds or choices and one doc
line. Every value goes through `yamlcheck.Section`, so errors name the file, the dotted key and
the reason, and keys nobody declared are reported as unknown. A Group may hold Groups (a
sub-record read from its own section) and cross-field checks, which raise through `where`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import sys
from typing import Any, Callable

from hexa_offboard.yamlcheck import Section

REQUIRED = dataclasses.MISSING  # a key without a default must be given


@dataclasses.dataclass(frozen=True)
class Same:
    """A default that is another key's value in the same group: `Same("auto_arm")`."""

    path: str


@dataclasses.dataclass(frozen=True)
class Computed:
    """A default computed from the keys read before it: `Computed(fn(values), "text for the docs")`.
    `values` also holds the reader's context (the parent's values and what the caller passed as
    `ctx`), under the group's own: a sub-section's default may depend on the file it sits in."""

    fn: Callable
    text: str


@dataclasses.dataclass(frozen=True)
class Key:
    path: str  # inside the group's section, dotted for sub-sections
    kind: str  # number | integer | boolean | string | id | vector | custom | ignored
    default: Any = REQUIRED  # a value (None: the key may be absent or null), REQUIRED, Same, Computed
    doc: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple | None = None
    length: int | None = None  # vector
    field: str | None = None  # the record's attribute (default: the last part of the path)
    machine: str | None = None  # the field of the state machine's config this key also sets
    when: tuple | None = None  # (sibling path, values): read only when that key has one of them
    off: Any = None  # the field's value when `when` says the key does not apply
    read_fn: Callable | None = None  # custom: (section, name, values, ctx) -> value
    shown_default: str | None = None  # the docs table's default where it is not a plain value
    shown_type: str | None = None
    nonempty: bool = False  # string: blank is an error
    refused: dict | None = None  # string: value -> why it is not accepted (before the choices)
    items: "Group | None" = None  # custom: the keys its reader reads (for the docs table)
    many: bool = False  # items is the layout of each element of a list

    # -- one constructor per kind, so a declaration reads as a line of a table:
    # Key.number / integer / boolean / string / id (a MAVLink id, 1..255, or null) (path, default, ...)
    number = classmethod(lambda cls, path, default=REQUIRED, **kw: cls(path, "number", default, **kw))
    integer = classmethod(lambda cls, path, default=REQUIRED, **kw: cls(path, "integer", default, **kw))
    boolean = classmethod(lambda cls, path, default=REQUIRED, **kw: cls(path, "boolean", default, **kw))
    string = classmethod(lambda cls, path, default=REQUIRED, **kw: cls(path, "string", default, **kw))
    id = classmethod(lambda cls, path, default=REQUIRED, **kw: cls(path, "id", default, **kw))

    @classmethod
    def vector(cls, path, length, default=REQUIRED, **kw) -> "Key":
        return cls(path, "vector", default, length=length, **kw)

    @classmethod
    def custom(cls, path, read, default=REQUIRED, **kw) -> "Key":
        return cls(path, "custom", default, read_fn=read, **kw)

    @classmethod
    def ignored(cls, path, doc) -> "Key":
        """A section that belongs to someone else: accepted, not read."""
        return cls(path, "ignored", None, doc=doc, field="")

    @property
    def name(self) -> str:
        return self.path.rsplit(".", 1)[-1]

    @property
    def attr(self) -> str:
        return self.name if self.field is None else self.field

    @property
    def required(self) -> bool:
        return self.default is REQUIRED and self.when is None

    def read(self, sec: Section, values: dict, ctx: dict):
        name = self.name
        default = self.default
        if isinstance(default, Same):
            default = values[default.path]
        elif isinstance(default, Computed):
            default = default.fn(ctx)  # the group's values over its context (Group.read passes both)
        if default is None and self.kind in ("number", "integer", "string", "vector") and sec.raw(name, None) is None:
            return None
        bounds = {k: v for k, v in (("gt", self.gt), ("ge", self.ge), ("lt", self.lt), ("le", self.le)) if v is not None}
        kind = self.kind
        if kind == "number":
            return sec.number(name, default, **bounds)
        if kind == "integer":
            return sec.integer(name, default, **bounds)
        if kind == "boolean":
            return sec.boolean(name, default)
        if kind == "string":
            if self.refused and sec.raw(name, None) in self.refused:
                raise sec.error(name, self.refused[sec.raw(name)])
            value = sec.string(name, default, choices=self.choices)
            if self.nonempty and not value.strip():
                raise sec.error(name, "must not be empty")
            return value
        if kind == "id":
            if sec.raw(name, default) is None:
                return None
            return sec.integer(name, default, ge=1, le=255)
        if kind == "vector":
            d = default if default is REQUIRED else list(default)
            return tuple(sec.vector(name, self.length, d, **bounds))
        if kind == "custom":
            return self.read_fn(sec, name, values, ctx)
        if kind == "ignored":
            sec.raw(name, None)
            return None
        raise ValueError(f"unknown kind {kind!r} of key {self.path}")

    # -- the docs table
    def doc_type(self) -> str:
        if self.shown_type:
            return self.shown_type
        if self.kind == "vector":
            return f"{self.length} numbers"
        return {"id": "id 1-255 or null", "ignored": "section"}.get(self.kind, self.kind)

    def doc_default(self) -> str:
        if self.shown_default is not None:
            return self.shown_default
        if self.kind == "ignored":
            return ""
        d = self.default
        if d is REQUIRED:
            return "required"
        if isinstance(d, Same):
            return f"= {d.path}"
        if isinstance(d, Computed):
            return d.text
        return _show(d)

    def doc_allowed(self) -> str:
        parts = []
        for op, v in (("> ", self.gt), (">= ", self.ge), ("< ", self.lt), ("<= ", self.le)):
            if v is not None:
                parts.append(f"{op}{_show(v)}")
        if self.kind == "id":
            parts.append("1-255, null")
        if self.choices:
            parts.append(" \\| ".join(f"`{c}`" for c in self.choices))
        if self.nonempty:
            parts.append("not empty")
        return ", ".join(parts)

    def doc_meaning(self) -> str:
        return self.doc + (f" ({_when_text(self.when)} only)" if self.when else "")


@dataclasses.dataclass(frozen=True)
class Group:
    """A section read into one record (a frozen dataclass named `name`, one field per entry)."""

    name: str  # the record class's name
    path: str  # the section's key in its parent ("" for a file's top level)
    entries: tuple  # Key and Group, in the order they are read and the record's fields
    checks: tuple = ()  # fn(values, where, ctx): cross-field checks; where(path, reason) -> ConfigError
    doc: str = ""  # for a Group inside a Group: its docs-table line
    field: str | None = None
    extra: tuple = ()  # (name, type, default) fields of the record that are not keys, first

    @property
    def attr(self) -> str:
        return (self.path.rsplit(".", 1)[-1] if self.field is None else self.field)

    @property
    def required(self) -> bool:
        return any(e.required for e in self.entries)

    @property
    def when(self):
        return None

    def __post_init__(self):
        object.__setattr__(self, "record", _make_record(self))  # the frozen dataclass it reads into

    def reads_into(self, cls):
        """Class decorator: read into `cls`, a subclass of `record` that adds methods."""
        if not issubclass(cls, self.record):
            raise TypeError(f"{cls.__name__} must subclass {self.name}'s record")
        object.__setattr__(self, "record", cls)
        return cls

    def read(self, sec: Section, ctx: dict | None = None, **extra):
        """The record from section `sec` (finished: unknown keys are errors). `extra` fills the
        non-key fields; `ctx` is what checks and custom readers may look at (parent values)."""
        ctx = dict(ctx or {})
        values: dict = {}
        subs: dict = {"": sec}

        def section_of(path: str) -> tuple[Section, str]:
            parent, _, leaf = path.rpartition(".")
            if parent not in subs:
                up, name = section_of(parent)
                subs[parent] = up.section(name) if self._needs(parent) else up.section(name, {})
            return subs[parent], leaf

        def where(path: str | None, reason: str):  # None: the section itself
            if path is None:
                return sec.error(None, reason)
            s, leaf = section_of(path)
            return s.error(leaf, reason)

        for e in self.entries:
            key = e.path
            s, leaf = section_of(key)
            if e.when is not None:
                other, allowed = e.when
                if values[other] not in allowed:
                    values[key] = e.off
                    continue
            if isinstance(e, Group):
                child = s.section(leaf) if e.required else s.section(leaf, {})
                values[key] = e.read(child, {**ctx, **values})
            else:
                values[key] = e.read(s, values, {**ctx, **values})
        for path in sorted(subs, key=lambda p: -p.count(".") - (p != "")):
            subs[path].finish()  # unknown keys first: a typo explains more than what it caused
        for check in self.checks:
            check(values, where, ctx)
        fields = dict(extra)
        for e in self.entries:
            if e.attr:
                fields[e.attr] = values[e.path]
        return self.record(**fields)

    def _needs(self, section_path: str) -> bool:
        prefix = section_path + "."
        return any(e.required and e.path.startswith(prefix) for e in self.entries)

    # -- walking the declaration
    def keys(self, prefix: str = ""):
        """(dotted path from the file's top, Key or Group, attribute path in the record) for every
        entry, depth first."""
        for e in self.entries:
            path = f"{prefix}{e.path}"
            if isinstance(e, Group):
                if e.doc:
                    yield path, e, (e.attr,)
                for p, k, attrs in e.keys(path + "."):
                    yield p, k, None if attrs is None else (e.attr, *attrs)
            else:
                yield path, e, (e.attr,)
                if e.items is not None:
                    for p, k, _ in e.items.keys(path + ("[]." if e.many else ".")):
                        yield p, k, None  # read by the custom reader: no attribute path of ours

    def defaults(self) -> dict:
        """Dotted path -> default for every key with a plain default (Same: the other's)."""
        out = {}
        for p, k, _ in self.keys():
            if isinstance(k, Key) and k.kind != "ignored" and k.default is not REQUIRED and not isinstance(k.default, Computed):
                d = k.default
                out[p] = out[p.rsplit(".", 1)[0] + "." + d.path if "." in p else d.path] if isinstance(d, Same) else d
        return out

    def doc_table(self) -> str:
        rows = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
        for path, k, _ in self.keys():
            if isinstance(k, Group):
                rows.append(f"| `{path}` | section | {'required' if k.required else ''} | | {k.doc} |")
            else:
                rows.append(f"| `{path}` | {k.doc_type()} | {k.doc_default()} | {k.doc_allowed()} | {k.doc_meaning()} |")
        return "\n".join(rows) + "\n"


def _make_record(group: Group):
    """A frozen dataclass with the extra fields, then one field per entry; the defaults are the
    declaration's where every later field has one too (positional construction stays valid)."""
    specs = []
    for name, typ, default in group.extra:
        specs.append((name, typ, default))
    for e in group.entries:
        if not e.attr:
            continue
        default = dataclasses.MISSING
        if isinstance(e, Key) and e.default is not REQUIRED and not isinstance(e.default, (Same, Computed)):
            default = tuple(e.default) if isinstance(e.default, list) else e.default
        elif isinstance(e, Key) and e.when is not None:
            default = e.off
        elif isinstance(e, Group) and not e.required:
            try:
                default = e.record()  # a section left out reads as all its defaults
            except TypeError:  # a default that depends on another key (Same, Computed)
                pass
        specs.append((e.attr, _TYPES.get(getattr(e, "kind", None), Any), default))
    seen_required = False
    fields = []
    for name, typ, default in reversed(specs):
        if default is dataclasses.MISSING:
            seen_required = True
        if seen_required or default is dataclasses.MISSING:
            fields.append((name, typ))
        elif type(default).__hash__ is None:  # a dict or list default: each record its own copy
            fields.append((name, typ, dataclasses.field(default_factory=functools.partial(copy.copy, default))))
        else:
            fields.append((name, typ, dataclasses.field(default=default)))
    cls = dataclasses.make_dataclass(group.name, list(reversed(fields)), frozen=True)
    cls.__doc__ = f"Read from `{group.path or 'the top level'}`: one field per declared key."
    return cls


_TYPES = {"number": float, "integer": int, "boolean": bool, "string": str, "id": "int | None", "vector": tuple}


def _show(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}" if math.isfinite(v) else str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return str(v)


def _when_text(when) -> str:
    other, allowed = when
    return f"{other}: {' / '.join(map(str, allowed))}"


# ------------------------------------------------------------------ docs between markers


@dataclasses.dataclass(frozen=True)
class DocTable:
    """A group's key table kept in a docs file between two marker lines."""

    group: Group
    path: str
    begin: str
    end: str

    def generated(self) -> str:
        return self.group.doc_table()

    def committed(self) -> str:
        with open(self.path, encoding="utf-8") as fh:
            return between(fh.read(), self.begin, self.end)

    def write(self) -> None:
        with open(self.path, encoding="utf-8") as fh:
            text = replace_between(fh.read(), self.begin, self.end, self.generated())  # before truncating
        with open(self.path, "w", encoding="utf-8") as fh:
            fh.write(text)

    def main(self, argv, prog: str) -> int:
        """`prog [--write]`: print the table, or write it into the docs file."""
        if argv == []:
            sys.stdout.write(self.generated())
            return 0
        if argv == ["--write"]:
            self.write()
            print(f"wrote the key table into {self.path}")
            return 0
        print(f"usage: {prog} [--write]", file=sys.stderr)
        return 2


def replace_between(text: str, begin: str, end: str, body: str) -> str:
    """`text` with everything between the lines `begin` and `end` replaced by `body`."""
    a = text.index(begin) + len(begin)
    b = text.index(end, a)
    return text[:a] + "\n" + body + text[b:]


def between(text: str, begin: str, end: str) -> str:
    a = text.index(begin) + len(begin)
    return text[a : text.index(end, a)].lstrip("\n")

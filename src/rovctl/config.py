"""One declarative schema for every configuration table (scenarios, vessel files, set-ups).

Each table is declared once as a :class:`Schema` of :class:`Field` s — kind, shape, bounds,
finiteness, unit, default and a one-line doc. From that one declaration come

* parsing with one-line errors (:meth:`Schema.parse`): file, dotted key and what is wrong; an
  unknown key is rejected with the list of the allowed ones;
* the resolved dump (:meth:`Schema.dump`): every default filled in, plain TOML data that
  :meth:`Schema.parse` reads back to the same values (paths are written absolute);
* the documentation (:meth:`Schema.markdown`): the tables of docs/scenarios.md.

Usage (a new ``[supervisor]`` table)::

    from dataclasses import dataclass
    from rovctl.config import Schema, number, boolean

    SUPERVISOR = Schema("supervisor", {
        "enabled": boolean(True, "run the supervisor"),
        "altitude_timeout": number(5.0, "no valid altitude for longer than this: climb", unit="s", gt=0),
        "min_altitude": number(1.0, "climb first below this true or estimated altitude", unit="m", ge=0),
    }, doc="fault supervision")

    @dataclass(frozen=True)
    class SupervisorConfig:
        enabled: bool = True
        altitude_timeout: float = 5.0
        min_altitude: float = 1.0

        @classmethod
        def from_dict(cls, d, source="<dict>"):
            return cls(**SUPERVISOR.parse(d, source))   # InputError(msg, source, "supervisor.<key>")

        def to_dict(self):
            return SUPERVISOR.dump(self)                 # for scenario_to_dict

The field's name is the TOML key; ``attr=`` maps it to a differently named attribute, and a
``table`` field with ``flatten=True`` reads its sub-table's attributes from the same object.
:class:`Table` only tracks which keys of a table were read (the scenario's top level, whose
tables belong to several modules); every value is checked by a declared field.

Why a small layer of our own rather than pydantic/msgspec: the tables are few and flat, the
values are numpy arrays and physical bounds, errors must be one line with the file and the
dotted key, and the same declaration must render the docs; a 300-line module does all that,
adds no dependency to a numerical package, and keeps the frozen dataclasses the rest of
rovctl already uses.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from .errors import InputError

__all__ = [
    "REQUIRED",
    "Field",
    "Schema",
    "Table",
    "number",
    "integer",
    "boolean",
    "string",
    "choice",
    "vector",
    "matrix",
    "list_of",
    "table",
    "mapping",
    "path",
    "markdown_tables",
    "TypedHere",
    "typed_here",
    "relative_base",
]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()
"""Marker default of a field that must be given."""


class TypedHere(str):
    """A value the user typed where they stand — ``--set KEY=VALUE`` on the command line, a
    ``set={KEY: VALUE}`` from Python — rather than in a file: as a relative file name it is read from
    the current working directory, not from the folder of the scenario file it overrides."""

    __slots__ = ()


def typed_here(value):
    """``value`` with every string in it (inside lists and tables too) marked :class:`TypedHere`."""
    if isinstance(value, str):
        return TypedHere(value)
    if isinstance(value, Mapping):
        return {k: typed_here(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(typed_here(v) for v in value)
    return value


def relative_base(value, base_dir) -> Path:
    """The folder a relative file name ``value`` is read from: the current working directory for a
    :class:`TypedHere` value, else ``base_dir`` (the folder of the file that names it)."""
    return Path.cwd() if isinstance(value, TypedHere) else Path(base_dir)

_KINDS = ("number", "integer", "boolean", "string", "choice", "vector", "matrix", "list", "table", "map", "path",
          "any")


@dataclass(frozen=True)
class Field:
    """One key of a table: what it holds and how it is checked, dumped and documented.

    Attributes
    ----------
    kind : str
        ``number``, ``integer``, ``boolean``, ``string``, ``choice``, ``vector`` (``n`` numbers),
        ``matrix`` (``shape``), ``list`` (of ``item`` fields or ``schema`` tables), ``table``
        (a ``schema``), ``map`` (free keys, ``item`` values; ``keys`` restricts them), ``path``
        (a file, relative to the file that names it), ``any`` (checked by the owner).
    default : object
        Value when the key is absent; :data:`REQUIRED` when it must be given; ``None`` for
        "not set" (not dumped).
    doc, unit : str
        One line of documentation; the SI unit (``""`` for none).
    min, max : float, optional
        Bounds of a number (of every entry of a vector); ``gt``/``lt`` of the helpers set
        ``min_open``/``max_open``.
    allow_inf : bool
        Whether ±inf passes the finiteness check (``"inf"``: no limit).
    n, shape : int, tuple
        Vector length, matrix shape.
    broadcast : bool
        A single number stands for all ``n`` entries of a vector.
    choices, keys : tuple of str
        Allowed values of a choice (or of every list item); allowed keys of a map.
    item : Field
        Field of every list entry / map value.
    schema : Schema
        The sub-table (``table``) or the item table (``list``).
    attr : str
        Attribute name on the config object (default: the key).
    flatten : bool
        A ``table`` whose fields are attributes of the parent object.
    must_exist : bool
        A ``path`` must name an existing file.
    convert : callable
        Applied to the checked value (e.g. ``tuple``).
    parser : callable
        ``parser(value, source, key) -> value`` checks an ``any`` field (a value of several forms,
        such as ``"dare"`` or a number); ``text`` is then its type in the docs.
    unparse : callable
        Attribute value → plain TOML data, when ``convert`` changed its form (e.g. a mask).
    """

    kind: str
    default: Any = REQUIRED
    doc: str = ""
    unit: str = ""
    min: float | None = None
    max: float | None = None
    min_open: bool = False
    max_open: bool = False
    allow_inf: bool = False
    n: int | None = None
    shape: tuple | None = None
    broadcast: bool = False
    choices: tuple = ()
    keys: tuple = ()
    item: "Field | None" = None
    schema: "Schema | None" = None
    attr: str | None = None
    flatten: bool = False
    must_exist: bool = True
    convert: Callable | None = None
    parser: Callable | None = None
    text: str = ""
    unparse: Callable | None = None

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"unknown field kind {self.kind!r}")

    # -- parsing -------------------------------------------------------------------------------

    def check(self, value, source, key: str, base_dir=None):
        """The checked (and converted) value, or :class:`InputError` naming ``source`` and ``key``."""
        v = self._check(value, source, key, base_dir)
        return self.convert(v) if self.convert is not None else v

    def _check(self, v, src, key, base_dir):
        k = self.kind
        if k == "number":
            return self._bounded(_as_number(v, src, key, self.allow_inf), src, key)
        if k == "integer":
            if isinstance(v, bool) or not isinstance(v, int):
                raise InputError(f"must be an integer, got {v!r}", src, key)
            return int(self._bounded(v, src, key))
        if k == "boolean":
            if not isinstance(v, bool):
                raise InputError(f"must be true or false, got {v!r}", src, key)
            return v
        if k == "string":
            if not isinstance(v, str):
                raise InputError(f"must be a string, got {v!r}", src, key)
            return v
        if k == "choice":
            if not isinstance(v, str) or v not in self.choices:
                raise InputError(f"must be one of {', '.join(self.choices)}; got {v!r}", src, key)
            return v
        if k == "vector":
            if self.n is None:  # any length ≥ 1; one number is a list of one
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    v = [v]
                if not isinstance(v, (list, tuple)) or not v:
                    raise InputError(f"must be a number or a non-empty list of numbers, got {v!r}", src, key)
                n = len(v)
                return self._array(v, src, key, (n,))
            return self._array(v, src, key, (self.n,))
        if k == "matrix":
            return self._array(v, src, key, tuple(self.shape))
        if k == "path":
            if not isinstance(v, str) or not v.strip():
                raise InputError(f"must be a file name, got {v!r}", src, key)
            p = Path(v).expanduser()
            if not p.is_absolute():
                p = relative_base(v, base_dir if base_dir is not None else Path(str(src)).parent) / p
            p = p.absolute()
            if self.must_exist and not p.is_file():
                if p.is_dir():
                    raise InputError(f"{v!r} is a folder, expected a file", src, key)
                if p.exists():
                    raise InputError(f"{v!r} is not a regular file", src, key)
                raise InputError(f"file {v!r} not found ({p})", src, key)
            return str(p)
        if k == "table":
            return self.schema.parse(v, src, key, base_dir=base_dir)
        if k == "list":
            if not isinstance(v, (list, tuple)):
                raise InputError("must be a list" + (" of tables" if self.schema else ""), src, key)
            if self.schema is not None:
                return [self.schema.parse(x, src, f"{key}[{i}]", base_dir=base_dir) for i, x in enumerate(v)]
            out = []
            for i, x in enumerate(v):  # the key stays the TOML key; the entry is named in the message
                try:
                    out.append(self.item.check(x, src, key, base_dir))
                except InputError as exc:
                    raise InputError(f"entry {i + 1}: {exc.reason}", src, key) from None
            return out
        if k == "map":
            if v is None:
                v = {}
            if not isinstance(v, Mapping):
                raise InputError("must be a table", src, key)
            out = {}
            for name, x in v.items():
                if self.keys and name not in self.keys:
                    raise InputError(f"unknown key (allowed here: {', '.join(self.keys)})", src, f"{key}.{name}")
                out[name] = self.item.check(x, src, f"{key}.{name}", base_dir) if self.item else x
            return out
        return self.parser(v, src, key) if self.parser is not None else v  # "any"

    def _bounded(self, v, src, key):
        lo, hi = self.min, self.max
        if lo is not None and (v <= lo if self.min_open else v < lo):
            if lo == 0:
                raise InputError(f"must {'be positive' if self.min_open else 'not be negative'}, got {v:g}", src, key)
            raise InputError(f"must be {'greater than' if self.min_open else 'at least'} {lo:g}, got {v:g}", src, key)
        if hi is not None and (v >= hi if self.max_open else v > hi):
            raise InputError(f"must be {'below' if self.max_open else 'at most'} {hi:g}, got {v:g}", src, key)
        return v

    def _array(self, v, src, key, shape):
        what = f"a list of {shape[0]} numbers" if len(shape) == 1 else f"a {'×'.join(map(str, shape))} list of lists of numbers"
        if self.broadcast and isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [float(v)] * shape[0]
        if isinstance(v, str) or _has_bool(v):
            raise InputError(f"must be {what}, got {v!r}", src, key)
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"must be {what}", src, key) from None
        if a.shape != shape:
            raise InputError(f"must be {what}, got shape {a.shape}", src, key)
        if np.any(np.isnan(a)) or (not self.allow_inf and not np.all(np.isfinite(a))):
            raise InputError("must be finite numbers", src, key)
        lo, hi = self.min, self.max
        if lo is not None and np.any(a <= lo if self.min_open else a < lo):
            if lo == 0:
                raise InputError("must be positive" if self.min_open else "must not be negative", src, key)
            raise InputError(f"every entry must be {'greater than' if self.min_open else 'at least'} {lo:g}", src, key)
        if hi is not None and np.any(a >= hi if self.max_open else a > hi):
            raise InputError(f"every entry must be {'below' if self.max_open else 'at most'} {hi:g}", src, key)
        return a

    # -- dumping -------------------------------------------------------------------------------

    def plain(self, v):
        """``v`` (an attribute value) as plain TOML data (``None``: not written)."""
        if v is None:
            return None
        if self.unparse is not None:
            return _plain(self.unparse(v))
        if self.kind == "table":
            return self.schema.dump(v)
        if self.kind == "list" and self.schema is not None:
            return [self.schema.dump(x) for x in v]
        return _plain(v)

    # -- docs ----------------------------------------------------------------------------------

    def type_text(self) -> str:
        """The kind as the docs show it (``number``, ``6 numbers``, ``one of a, b``…)."""
        k = self.kind
        if self.text:
            return self.text
        if k == "vector":
            if self.n is None:
                return "numbers (one or a list)"
            return f"{self.n} numbers" + (" (or one)" if self.broadcast else "")
        if k == "matrix":
            return f"{'×'.join(map(str, self.shape))} numbers"
        if k == "choice":
            return "one of " + ", ".join(f"`{c}`" for c in self.choices)
        if k == "list":
            return "list of tables" if self.schema else f"list of {self.item.type_text()}"
        if k == "map":
            return f"table of {self.item.type_text() if self.item else 'values'} by name"
        if k == "path":
            return "file path"
        return k

    def bounds_text(self) -> str:
        """The bounds as the docs show them (``> 0``, ``[0, 1]``…)."""
        lo, hi = self.min, self.max
        if lo is None and hi is None:
            return "finite" if self.kind in ("number", "vector", "matrix") and not self.allow_inf else ""
        if lo is not None and hi is not None:
            return f"{'(' if self.min_open else '['}{lo:g}, {hi:g}{')' if self.max_open else ']'}"
        if lo is not None:
            return f"{'>' if self.min_open else '≥'} {lo:g}"
        return f"{'<' if self.max_open else '≤'} {hi:g}"


def _has_bool(v) -> bool:
    if isinstance(v, bool):
        return True
    if isinstance(v, (list, tuple)):
        return any(_has_bool(x) for x in v)
    return False


def _as_number(v, src, key, allow_inf=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise InputError(f"must be a number, got {v!r}", src, key)
    try:
        f = float(v)
    except OverflowError:  # an integer beyond float range
        raise InputError("must be finite", src, key) from None
    if math.isnan(f) or (math.isinf(f) and not allow_inf):
        raise InputError("must be finite", src, key)
    return f


def _plain(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        if hasattr(v, "to_dict"):
            return v.to_dict()
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    return v


# -- field helpers: the declaration vocabulary --------------------------------------------------


def _bounds(ge, gt, le, lt) -> dict:
    return {"min": gt if gt is not None else ge, "min_open": gt is not None,
            "max": lt if lt is not None else le, "max_open": lt is not None}


def number(default=REQUIRED, doc="", *, unit="", ge=None, gt=None, le=None, lt=None, allow_inf=False, **kw) -> Field:
    """A finite number (``allow_inf``: ±inf allowed), with bounds ``ge``/``gt``/``le``/``lt``."""
    return Field("number", default, doc, unit, allow_inf=allow_inf, **_bounds(ge, gt, le, lt), **kw)


def integer(default=REQUIRED, doc="", *, unit="", ge=None, le=None, **kw) -> Field:
    """An integer with closed bounds."""
    return Field("integer", default, doc, unit, **_bounds(ge, None, le, None), **kw)


def boolean(default=REQUIRED, doc="", **kw) -> Field:
    """true or false."""
    return Field("boolean", default, doc, **kw)


def string(default=REQUIRED, doc="", **kw) -> Field:
    """Any string."""
    return Field("string", default, doc, **kw)


def choice(choices: Iterable[str], default=REQUIRED, doc="", **kw) -> Field:
    """One string of ``choices``."""
    return Field("choice", default, doc, choices=tuple(choices), **kw)


def vector(n: int, default=REQUIRED, doc="", *, unit="", ge=None, gt=None, le=None, lt=None, allow_inf=False,
           broadcast=False, **kw) -> Field:
    """``n`` finite numbers (bounds apply to every entry), as a float array."""
    return Field("vector", default, doc, unit, n=n, broadcast=broadcast, allow_inf=allow_inf,
                 **_bounds(ge, gt, le, lt), **kw)


def matrix(shape: tuple, default=REQUIRED, doc="", *, unit="", **kw) -> Field:
    """A list of lists of finite numbers of ``shape``, as a float array."""
    return Field("matrix", default, doc, unit, shape=tuple(shape), **kw)


def list_of(item: "Field | Schema", default=REQUIRED, doc="", **kw) -> Field:
    """A list of ``item`` values (a :class:`Field`) or tables (a :class:`Schema`)."""
    if isinstance(item, Schema):
        return Field("list", default, doc, schema=item, **kw)
    return Field("list", default, doc, item=item, **kw)


def table(schema: "Schema", doc="", *, default: Any = "empty", **kw) -> Field:
    """A sub-table declared by ``schema``: absent, it is parsed from an empty table (the default),
    is ``None`` (``default=None``: an optional table) or an error (``default=REQUIRED``)."""
    return Field("table", {} if default == "empty" else default, doc or schema.doc, schema=schema, **kw)


def mapping(item: Field | None = None, default=None, doc="", *, keys: Iterable[str] = (), **kw) -> Field:
    """A table of free keys (restricted to ``keys`` if given) with ``item`` values."""
    return Field("map", {} if default is None else default, doc, item=item, keys=tuple(keys), **kw)


def path(default=REQUIRED, doc="", *, must_exist=True, **kw) -> Field:
    """A file name, relative to the folder of the file that names it (to the current working
    directory when typed on the command line: :class:`TypedHere`); parsed and dumped absolute."""
    return Field("path", default, doc, must_exist=must_exist, **kw)


# -- tables -------------------------------------------------------------------------------------


class Schema:
    """The declaration of one table: its fields, in order.

    Parameters
    ----------
    key : str
        Dotted key of the table in its file (``"controller.mrac"``; ``""`` for the top level).
    fields : mapping of str to Field
        The keys, in the order they are documented and dumped.
    doc : str
        One line describing the table.
    """

    def __init__(self, key: str, fields: Mapping[str, Field], doc: str = ""):
        self.key = key
        self.fields = dict(fields)
        self.doc = doc

    def __repr__(self) -> str:
        return f"Schema({self.key!r}, {list(self.fields)})"

    def _key(self, where: str | None, name: str) -> str:
        w = self.key if where is None else where
        return f"{w}.{name}" if w else name

    def parse(self, data, source="<dict>", where: str | None = None, *, base_dir=None) -> dict:
        """Check ``data`` and return ``{attribute: value}`` with every default filled in.

        Parameters
        ----------
        data : mapping or None
            The table as read (``None``: empty).
        source : str or path
            The file, for error messages (relative paths are read from its folder).
        where : str, optional
            Dotted key of the table (default: the schema's ``key``).
        base_dir : path, optional
            Folder that relative ``path`` fields are read from (default: the folder of ``source``).

        Raises
        ------
        InputError
            ``source: where.key: what is wrong`` — an unknown key (listing the allowed ones), a
            missing one, a wrong type, shape or bound.
        """
        w = self.key if where is None else where
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise InputError("must be a table", source, w or None)
        for k in data:
            if k not in self.fields:
                raise InputError(f"unknown key (allowed here: {', '.join(self.fields) or 'none'})", source,
                                 self._key(w, k))
        out: dict = {}
        for name, f in self.fields.items():
            key = self._key(w, name)
            if name in data:
                v = f.check(data[name], source, key, base_dir)
            elif f.default is REQUIRED:
                raise InputError("missing key", source, key)
            elif f.default is None:
                v = None
            elif f.kind == "table":
                v = f.schema.parse(f.default, source, key, base_dir=base_dir)
            else:
                v = f.check(f.default, source, key, base_dir)
            if f.flatten:
                out.update(v)
            else:
                out[f.attr or name] = v
        return out

    def dump(self, obj) -> dict:
        """The table as plain TOML data from an object (or mapping) holding the attributes."""
        get = (lambda a: obj.get(a)) if isinstance(obj, Mapping) else (lambda a: getattr(obj, a, None))
        out: dict = {}
        for name, f in self.fields.items():
            if f.flatten:
                v = f.schema.dump(obj)
            else:
                v = f.plain(get(f.attr or name))
            if v is not None:
                out[name] = v
        return out

    def markdown(self, title: str | None = None) -> str:
        """The table's fields as a Markdown table (key, type, unit, default, bounds, meaning)."""
        title = title or (f"[{self.key}]" if self.key else "(top level)")
        lines = [f"#### `{title}`" + (f" — {self.doc}" if self.doc else ""), "",
                 "| key | type | unit | default | allowed | meaning |", "|---|---|---|---|---|---|"]
        subs = []
        for name, f in self.fields.items():
            if f.kind == "table" or (f.kind == "list" and f.schema is not None):
                subs.append(f.schema)
            d = "required" if f.default is REQUIRED else ("—" if f.default is None or f.kind == "table"
                                                        else f"`{_default_text(f.default)}`")
            lines.append(f"| `{name}` | {f.type_text()} | {f.unit or ''} | {d} | {f.bounds_text()} | "
                         f"{f.doc.replace('|', '/')} |")
        text = "\n".join(lines) + "\n"
        for s in subs:
            text += "\n" + s.markdown()
        return text


def _default_text(v) -> str:
    v = _plain(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "inf" if v == math.inf else f"{v:g}"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_default_text(x) for x in v) + "]"
    return str(v)


def markdown_tables(schemas: Iterable[Schema]) -> str:
    """The Markdown of several tables, one after another (the generated part of the docs)."""
    return "\n".join(s.markdown() for s in schemas)


# -- the view of a table whose keys are read by several owners ----------------------------------


class Table:
    """A view of one TOML table that records which keys were read, for a table whose sub-tables
    are handed to their owners' schemas (the scenario's top level); :meth:`finish` rejects the rest.

    Parameters
    ----------
    data : mapping
        The table.
    source : str
        File name for error messages.
    path : str
        Dotted key of the table (``"controller.mrac"``).
    """

    def __init__(self, data: Mapping | None, source, path: str):
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise InputError("must be a table", source, path)
        self.data = dict(data)
        self.source = source
        self.path = path
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        """The dotted key of ``name`` in this table (for error messages)."""
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        """Whether the table sets ``name``."""
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        """The value of ``name`` as given (``default`` if absent), marked as read."""
        self._used.add(name)
        return self.data.get(name, default)

    def sub(self, name: str) -> "Table":
        """The sub-table ``name`` (empty if absent) as a :class:`Table`."""
        self._used.add(name)
        return Table(self.data.get(name), self.source, self.key(name))

    def finish(self) -> None:
        """Raise for any key that no reader asked for (an unknown key)."""
        unknown = [k for k in self.data if k not in self._used]
        if unknown:
            allowed = ", ".join(sorted(self._used)) or "none"
            raise InputError(f"unknown key (allowed here: {allowed})", self.source, self.key(unknown[0]))

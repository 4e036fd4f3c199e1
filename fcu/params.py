"""Parameter registry: one dataclass per group, every field described.

Each parameter is a dataclass field made with :func:`param`, carrying its MAVLink
name (ArduPilot style, at most 16 characters), units, range, default and a
description. Groups are plain mutable dataclasses that the control code reads
directly (attribute access is the cheapest read there is); the :class:`ParamRegistry`
is the only writer, so every change is range-checked.

The registry serves the MAVLink parameter protocol (stable index order), persists to
the HAL's storage atomically, and renders ``docs/parameters.md``.

Stored blob (:data:`STORAGE_NAME`), format :data:`PARAMS_FORMAT_VERSION`: one header line, then
the text of :meth:`ParamRegistry.dumps` (``NAME,value`` lines, as Mission Planner's .param files)::

    #QAPM 2 <body bytes, decimal> <CRC-32 of the body, 8 lower-case hex digits>\n
    NAME,value\n ...

The header is a comment to any .param reader (an older build of this firmware included). A blob
is loaded whole or not at all: its header must be exactly the one this firmware would write for
its body (length and CRC-32), else nothing of it is applied, the defaults stay, and
:attr:`ParamRegistry.store_fault` says why. The headerless text of the previous build
(:data:`LEGACY_FORMAT_VERSION`) is still read, when it is whole UTF-8 text ending in a newline
(what that build always wrote); it has no checksum, so the vehicle rewrites it in the current
format at its next save.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

MAX_NAME_LEN = 16
STORAGE_NAME = "params.txt"
PARAMS_MAGIC = b"#QAPM"
PARAMS_FORMAT_VERSION = 2
LEGACY_FORMAT_VERSION = 1  # the headerless text of earlier builds
_HEADER_MAX = 64  # bytes: the header line is at most this long ("#QAPM 2 4294967295 ffffffff\n" is 28)


class ParamError(ValueError):
    """A parameter could not be set; ``reason`` says why in words a user can act on."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"{name}: {reason}")
        self.name = name
        self.reason = reason


@dataclass(frozen=True, slots=True)
class ParamMeta:
    """Metadata of one parameter."""

    name: str
    default: float
    units: str
    min: float
    max: float
    description: str
    integer: bool = False
    values: tuple[tuple[int, str], ...] = ()
    aliases: tuple[str, ...] = ()  # older spellings that read and write this parameter (not listed by index)

    def check(self, value: float) -> float:
        """Return ``value`` coerced to the parameter's type, or raise :class:`ParamError`."""
        if isinstance(value, bool):
            value = float(value)
        if not isinstance(value, int | float):
            raise ParamError(self.name, f"value {value!r} is not a number")
        if not math.isfinite(value):
            raise ParamError(self.name, f"value {value} is not finite")
        if self.integer:
            if abs(value - round(value)) > 1e-6:
                raise ParamError(self.name, f"value {value} must be an integer")
            value = round(value)
        if value < self.min or value > self.max:
            raise ParamError(
                self.name, f"value {value:g} is outside [{self.min:g}, {self.max:g}] {self.units}".rstrip()
            )
        if self.values and int(value) not in {v for v, _ in self.values}:
            allowed = ", ".join(f"{v}={label}" for v, label in self.values)
            raise ParamError(self.name, f"value {value:g} is not one of {allowed}")
        return value


def param(
    name: str,
    default: float,
    units: str,
    lo: float,
    hi: float,
    description: str,
    *,
    integer: bool = False,
    values: tuple[tuple[int, str], ...] = (),
    aliases: tuple[str, ...] = (),
) -> Any:
    """A dataclass field that is a parameter (see :class:`ParamMeta`)."""
    meta = ParamMeta(name, default, units, lo, hi, description, integer, values, aliases)
    return field(default=int(default) if integer else float(default), metadata={"param": meta})


def encode_params_blob(text: str) -> bytes:
    """The stored blob of the text form ``text`` (see the module's docstring)."""
    body = text.encode()
    return _params_header(len(body), zlib.crc32(body)) + body


def _params_header(n_bytes: int, crc: int) -> bytes:
    return b"%s %d %d %08x\n" % (PARAMS_MAGIC, PARAMS_FORMAT_VERSION, n_bytes, crc)


def decode_params_blob(blob: bytes) -> tuple[str, int] | str:
    """(text, format version) of a stored parameter blob, or the reason it is refused. Never raises.

    A blob that starts with ``#`` or names ``QAPM`` in its first line is taken as the current format
    (so that a damaged header is not read as headerless text); any other is the legacy text.
    """
    if not blob:
        return f"{STORAGE_NAME} is empty"
    first = blob[:_HEADER_MAX].split(b"\n", 1)[0]
    if blob[:1] == b"#" or PARAMS_MAGIC[1:] in first:
        nl = blob.find(b"\n", 0, _HEADER_MAX)
        if nl < 0:
            return f"{STORAGE_NAME} header cut or damaged"
        fields = blob[:nl].split(b" ")
        if len(fields) != 4 or fields[0] != PARAMS_MAGIC:
            return f"{STORAGE_NAME} header damaged"
        if fields[1] != b"%d" % PARAMS_FORMAT_VERSION:
            return f"{STORAGE_NAME} format {fields[1][:8].decode(errors='replace')} unknown"
        body = blob[nl + 1:]
        if blob[:nl + 1] != _params_header(len(body), zlib.crc32(body)):
            try:
                want = int(fields[2])
            except ValueError:
                return f"{STORAGE_NAME} header damaged"
            if want != len(body):
                return f"{STORAGE_NAME} is {len(body)} bytes after its header, want {want} (partial write?)"
            return f"{STORAGE_NAME} CRC mismatch"
        version = PARAMS_FORMAT_VERSION
    else:
        body = blob
        if not body.endswith(b"\n") or b"\0" in body:
            return f"{STORAGE_NAME} (format {LEGACY_FORMAT_VERSION}) is cut short or damaged"
        version = LEGACY_FORMAT_VERSION
    try:
        return body.decode(), version
    except UnicodeDecodeError:
        return f"{STORAGE_NAME} is not UTF-8 text"


class _Storage(Protocol):
    def storage_read(self, name: str) -> bytes | None: ...

    def storage_write(self, name: str, data: bytes) -> None: ...


@dataclass(slots=True)
class _Entry:
    meta: ParamMeta
    group: Any
    attr: str
    group_title: str


def group_params(group_cls: type) -> Iterator[tuple[str, ParamMeta]]:
    """(attribute, metadata) of each parameter field of a group dataclass."""
    for f in dataclasses.fields(group_cls):
        meta = f.metadata.get("param")
        if meta is not None:
            yield f.name, meta


class ParamRegistry:
    """All parameters of the vehicle, addressed by MAVLink name or index."""

    def __init__(self) -> None:
        self._entries: dict[str, _Entry] = {}
        self._aliases: dict[str, str] = {}  # alias -> parameter name
        self._order: list[str] = []
        self._listeners: list[Callable[[str, float], None]] = []
        self.store_fault = ""  # why the stored blob was refused at the last load (empty: none); pre-arm reads it
        self.loaded_format: int | None = None  # format version of the blob last loaded (None: none stored)

    # -- building -------------------------------------------------------------------
    def add_group(self, group: Any, title: str) -> Any:
        """Register every parameter field of the dataclass instance ``group``; returns it."""
        for attr, meta in group_params(type(group)):
            if len(meta.name) > MAX_NAME_LEN:
                raise ValueError(f"parameter name {meta.name!r} is longer than {MAX_NAME_LEN} characters")
            if meta.name in self._entries or meta.name in self._aliases:
                raise ValueError(f"parameter name {meta.name!r} registered twice")
            if not meta.min <= meta.default <= meta.max:
                raise ValueError(f"default of {meta.name} is outside its range")
            e = _Entry(meta, group, attr, title)
            self._entries[meta.name] = e
            self._order.append(meta.name)
            for alias in meta.aliases:
                if len(alias) > MAX_NAME_LEN or alias in self._entries or alias in self._aliases:
                    raise ValueError(f"alias {alias!r} of {meta.name} is too long or already a name")
                self._aliases[alias] = meta.name
        return group

    def _entry(self, name: str) -> _Entry:
        e = self._entries.get(name)
        if e is None:
            canonical = self._aliases.get(name)
            if canonical is None:
                raise ParamError(name, "no such parameter")
            e = self._entries[canonical]
        return e

    def canonical(self, name: str) -> str:
        """The parameter's own name for ``name`` (itself, or what an older spelling stands for)."""
        return self._entry(name).meta.name

    def subscribe(self, listener: Callable[[str, float], None]) -> None:
        """Call ``listener(name, value)`` after every successful set."""
        self._listeners.append(listener)

    # -- access ---------------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._entries or name in self._aliases

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        """Names in index order (the MAVLink ``param_index``)."""
        return list(self._order)

    def meta(self, name: str) -> ParamMeta:
        return self._entry(name).meta

    def index(self, name: str) -> int:
        return self._order.index(self._entry(name).meta.name)

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._order):
            raise ParamError(str(index), f"index out of range 0..{len(self._order) - 1}")
        return self._order[index]

    def get(self, name: str) -> float:
        e = self._entry(name)
        return getattr(e.group, e.attr)

    def set(self, name: str, value: float) -> float:
        """Set a parameter after checking it; returns the stored value or raises ParamError."""
        e = self._entry(name)
        v = e.meta.check(value)
        setattr(e.group, e.attr, v)
        for listener in self._listeners:
            listener(e.meta.name, v)
        return v

    def items(self) -> Iterable[tuple[str, float]]:
        for name in self._order:
            yield name, self.get(name)

    def reset_defaults(self) -> None:
        for name in self._order:
            self.set(name, self._entries[name].meta.default)

    # -- persistence ----------------------------------------------------------------
    def dumps(self) -> str:
        """Text form: one ``NAME,value`` line per parameter, as Mission Planner's .param files."""
        lines = []
        for name, value in self.items():
            lines.append(f"{name},{value:d}" if isinstance(value, int) else f"{name},{value!r}")
        return "\n".join(lines) + "\n"

    def loads(self, text: str) -> list[str]:
        """Apply a text form; bad lines are skipped. Returns a list of problems (empty when clean)."""
        problems: list[str] = []
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.replace("\t", ",").replace(" ", ",").split(",")
            parts = [p for p in parts if p]
            if len(parts) != 2:
                problems.append(f"line {lineno}: expected NAME,VALUE, got {raw!r}")
                continue
            name, text_value = parts
            try:
                value = float(text_value)
            except ValueError:
                problems.append(f"line {lineno}: {name}: value {text_value!r} is not a number")
                continue
            try:
                self.set(name, value)
            except ParamError as err:
                problems.append(f"line {lineno}: {err}")
        return problems

    def save(self, storage: _Storage) -> None:
        """Persist every value (one atomic blob write; raises what ``storage_write`` raises)."""
        storage.storage_write(STORAGE_NAME, encode_params_blob(self.dumps()))

    def load(self, storage: _Storage) -> list[str]:
        """Load persisted values, if any; returns the problems found. Never raises.

        A blob that fails its checks (see the module's docstring), or a storage that cannot be read,
        changes no value and sets :attr:`store_fault` (the vehicle refuses to arm on it); a good blob
        clears it, and its lines are applied one by one (a line naming an unknown parameter or a value
        out of range is skipped, with a problem).
        """
        try:
            blob = storage.storage_read(STORAGE_NAME)
        except OSError as err:
            self.store_fault = f"{STORAGE_NAME} unreadable: {type(err).__name__}"
            return [f"{self.store_fault}; values kept"]
        self.loaded_format = None
        if blob is None:
            self.store_fault = ""
            return []
        got = decode_params_blob(bytes(blob))
        if isinstance(got, str):
            self.store_fault = got
            return [f"{got}; values kept"]
        text, self.loaded_format = got
        self.store_fault = ""
        return self.loads(text)

    # -- documentation --------------------------------------------------------------
    def render_markdown(self) -> str:
        """The text of ``docs/parameters.md``."""
        out = [
            "# Parameters",
            "",
            "Generated from the parameter registry by `python -m gcs_tools.paramdoc`; do not edit by hand.",
            "A test fails when this file is out of date.",
            "",
        ]
        current = None
        for name in self._order:
            e = self._entries[name]
            if e.group_title != current:
                current = e.group_title
                out += [f"## {current}", "", "| Name | Default | Range | Units | Description |",
                        "|---|---|---|---|---|"]
            m = e.meta
            default = f"{int(m.default)}" if m.integer else f"{m.default:g}"
            desc = m.description
            if m.values:
                desc += " Values: " + ", ".join(f"{v} = {label}" for v, label in m.values) + "."
            if m.aliases:
                desc += " Also answers to " + ", ".join(f"`{a}`" for a in m.aliases) + "."
            out.append(f"| `{m.name}` | {default} | {m.min:g} … {m.max:g} | {m.units} | {desc} |")
            nxt = self._order.index(name) + 1
            if nxt == len(self._order) or self._entries[self._order[nxt]].group_title != current:
                out.append("")
        return "\n".join(out)

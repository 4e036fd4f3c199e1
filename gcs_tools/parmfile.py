"""ArduPilot parameter files (``.parm``), read and written.

Read: one parameter a line, as Mission Planner writes them (``NAME,VALUE``), as MAVProxy
does (``NAME VALUE``), or QGroundControl's tab-separated export (``SYSID COMPID NAME VALUE
TYPE``); ``#`` starts a comment; blank lines are skipped. Every error names the line.
Written: ``NAME,VALUE`` lines sorted by name, each value the shortest decimal of the
float32 the vehicle reported (integers without a decimal point), atomically.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gcs_tools.vehicle import PARAM_ID_LEN, ParamValue, UsageError, VehicleError
from quadarm_common.files import atomic_write_text

QGC_FIELDS = 5  # SYSID COMPID NAME VALUE TYPE


class ParmFileError(UsageError):
    """A parameter file cannot be read; the message names the file and line and says what is wrong."""


class ParamLoadError(VehicleError, RuntimeError):
    """Some parameters of a file were refused or are unknown to the vehicle (each is reported as it happens)."""


@dataclass(frozen=True, slots=True)
class ParmEntry:
    """One parameter of a file: its name, value and 1-based line."""

    name: str
    value: float
    line: int


def _fields(text: str) -> list[str]:
    if "," in text:
        return [f.strip() for f in text.split(",")]
    return text.split()


def read_parm(path: str | Path) -> list[ParmEntry]:
    """The parameters of a ``.parm`` file, in file order; raises :class:`ParmFileError`."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise ParmFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ParmFileError(f"{path}: cannot be read as a text file: {err}") from None
    entries: list[ParmEntry] = []
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        where = f"{path.name} line {lineno}"
        fields = _fields(text)
        if len(fields) == QGC_FIELDS and fields[0].isdigit() and fields[1].isdigit():
            fields = fields[2:4]
        if len(fields) != 2:
            raise ParmFileError(f"{where}: {text[:40]!r} is not NAME,VALUE (or NAME VALUE)")
        name, value_text = fields
        if not name or len(name) > PARAM_ID_LEN or not all("!" <= c <= "~" for c in name):
            raise ParmFileError(f"{where}: {name[:40]!r} is not a parameter name (1-{PARAM_ID_LEN} printable "
                                "characters)")
        try:
            value = float(value_text)
        except ValueError:
            raise ParmFileError(f"{where}: the value {value_text[:40]!r} of {name} is not a number") from None
        if not math.isfinite(value):
            raise ParmFileError(f"{where}: the value of {name} must be finite, not {value_text}")
        if name in seen:
            raise ParmFileError(f"{where}: {name} is set twice (first on line {seen[name]}); keep one")
        seen[name] = lineno
        entries.append(ParmEntry(name, value, lineno))
    return entries


def parm_text(values: Iterable[ParamValue]) -> str:
    """``NAME,VALUE`` lines, sorted by name."""
    return "".join(f"{pv.name},{pv.text}\n" for pv in sorted(values, key=lambda p: p.name))


def write_parm(path: str | Path, values: Iterable[ParamValue]) -> Path:
    """Write a ``.parm`` file atomically."""
    return atomic_write_text(path, parm_text(values))

"""On-board flight log: named message types with fixed fields, as ArduPilot's DataFlash.

Each message type is declared once (name, field names with units) and rows are
appended as tuples whose first element is the time in µs. The log lives in memory
with a row cap per type (oldest rows are kept and the overflow is counted, as a full
SD card would); ``to_text`` gives a CSV-like dump that ``gcs_tools`` turns into plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(slots=True)
class _Type:
    fields: tuple[str, ...]
    rows: list[tuple] = field(default_factory=list)
    dropped: int = 0


class FlightLog:
    """In-memory log of typed rows."""

    def __init__(self, max_rows_per_type: int = 500_000) -> None:
        self._types: dict[str, _Type] = {}
        self._max = max_rows_per_type

    def declare(self, name: str, fields: tuple[str, ...]) -> None:
        """Declare a message type; ``fields`` excludes the leading ``t_us``."""
        if name in self._types and self._types[name].fields != fields:
            raise ValueError(f"log type {name} redeclared with other fields")
        self._types.setdefault(name, _Type(fields))

    def write(self, name: str, row: tuple) -> None:
        """Append ``(t_us, *values)`` to type ``name``."""
        t = self._types[name]
        if len(t.rows) < self._max:
            t.rows.append(row)
        else:
            t.dropped += 1

    def types(self) -> list[str]:
        return list(self._types)

    def fields(self, name: str) -> tuple[str, ...]:
        return ("t_us", *self._types[name].fields)

    def rows(self, name: str) -> list[tuple]:
        return self._types[name].rows

    def columns(self, name: str) -> dict[str, list[float]]:
        """Column view of one type: field name -> list of values."""
        names = self.fields(name)
        cols: dict[str, list[float]] = {n: [] for n in names}
        for row in self._types[name].rows:
            for n, v in zip(names, row, strict=True):
                cols[n].append(v)
        return cols

    def to_text(self) -> str:
        out = []
        for name, t in self._types.items():
            out.append(f"FMT,{name},t_us," + ",".join(t.fields))
            out.extend(f"{name}," + ",".join(repr(v) for v in row) for row in t.rows)
        return "\n".join(out) + "\n"

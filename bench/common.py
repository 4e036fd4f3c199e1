"""Shared helpers of the benchmark scripts: delivery path, atomic writes, docs/benchmarks.md sections."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

from gcs_tools.files import atomic_write_bytes, atomic_write_text
from sitl.scenarios import DELIVERY_PATH_1  # re-exported for the benchmarks

__all__ = ["BENCH_DOC", "DELIVERY_PATH_1", "ROOT", "atomic_write_text", "machine_note", "print_json",
           "publish_image", "update_doc_section"]

ROOT = Path(__file__).resolve().parent.parent
BENCH_DOC = ROOT / "docs" / "benchmarks.md"


_HEADER = """# Benchmarks

Every figure on this page is written by a script under `bench/`; rerun the command given with each
section to reproduce it. Tests check behaviour; speed and accuracy are measured here.
"""


def update_doc_section(key: str, markdown: str) -> None:
    """Replace (or append) the section tagged ``key`` in docs/benchmarks.md."""
    start, end = f"<!-- bench:{key} -->", f"<!-- /bench:{key} -->"
    text = BENCH_DOC.read_text() if BENCH_DOC.exists() else _HEADER
    block = f"{start}\n{markdown.rstrip()}\n{end}"
    if start in text and end in text:
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        text = head + block + tail
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    atomic_write_text(BENCH_DOC, text)


DOC_IMG = ROOT / "docs" / "img"


def publish_image(src: Path) -> str:
    """Copy a plot into docs/img/ (atomically) and return its link relative to docs/benchmarks.md."""
    atomic_write_bytes(DOC_IMG / src.name, src.read_bytes())
    return f"img/{src.name}"


def machine_note() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def print_json(obj: dict) -> None:
    """The last stdout line of every benchmark is its JSON result."""
    print(json.dumps(obj, sort_keys=False))

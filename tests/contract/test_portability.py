"""fcu/ reaches the world only through fcu/hal.py."""

import ast
from pathlib import Path

import pytest

FCU = Path(__file__).resolve().parents[2] / "fcu"
FORBIDDEN = {"pybullet", "socket", "time", "sitl", "threading", "asyncio", "select", "subprocess"}
FORBIDDEN_FROM = {("pymavlink", "mavutil")}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append(node.module)
            found += [f"{node.module}.{a.name}" for a in node.names]
    return found


FILES = sorted(FCU.rglob("*.py"))


def test_there_are_fcu_files():
    assert len(FILES) > 10


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(FCU)))
def test_no_forbidden_imports(path):
    for name in _imports(path):
        root = name.split(".")[0]
        assert root not in FORBIDDEN, f"{path.name} imports {name}"
        assert name != "pymavlink.mavutil", f"{path.name} imports pymavlink.mavutil"
        for mod, attr in FORBIDDEN_FROM:
            assert name != f"{mod}.{attr}", f"{path.name} imports {name}"


def test_checker_catches_a_forbidden_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import time\nfrom pymavlink import mavutil\n")
    names = _imports(bad)
    assert "time" in names and "pymavlink.mavutil" in names

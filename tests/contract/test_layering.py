"""Dependencies point one way: gcs_tools → sitl → quadarm_common → fcu (checked on the source, by AST).

Every import counts, also one inside a function (a lazy import is still a dependency).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("fcu", "sitl", "gcs_tools", "quadarm_common")
# package -> the packages of this project it must not import
FORBIDDEN = {
    "fcu": {"sitl", "gcs_tools", "quadarm_common"},
    "sitl": {"gcs_tools"},
    "quadarm_common": {"sitl", "gcs_tools"},
}


def imported_roots(source: str, filename: str = "<source>") -> set[str]:
    """Top-level package names ``source`` imports (absolute imports; relative ones stay in their package)."""
    roots: set[str] = set()
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


FILES = [(pkg, path) for pkg in FORBIDDEN for path in sorted((ROOT / pkg).rglob("*.py"))]


def test_every_package_has_files():
    for pkg in PACKAGES:
        assert len(list((ROOT / pkg).rglob("*.py"))) >= 2, pkg


@pytest.mark.parametrize(("pkg", "path"), FILES, ids=[str(p.relative_to(ROOT)) for _, p in FILES])
def test_no_import_against_the_layering(pkg, path):
    bad = imported_roots(path.read_text(), str(path)) & FORBIDDEN[pkg]
    assert not bad, f"{path.relative_to(ROOT)} imports {', '.join(sorted(bad))}: {pkg}/ may not depend on it"


def test_the_checker_sees_plain_from_and_lazy_imports():
    source = "import gcs_tools.cli\nfrom sitl.server import x\ndef f():\n    import quadarm_common.files as q\n"
    assert imported_roots(source) >= {"gcs_tools", "sitl", "quadarm_common"}
    assert imported_roots("from . import sibling\nfrom .x import y\n") == set()

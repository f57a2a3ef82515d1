"""The physics and controller layers must never depend on the bus, the log format or the CLI.

Walks every module of ``grid`` and ``dac`` with ``ast`` (static, so a lazy import inside a function is caught
too) and fails on an import of zenoh, mcap, typer, rich or the ``federates`` package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"zenoh", "mcap", "typer", "rich", "federates"}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def _violations(package: Path) -> list[str]:
    bad = []
    for path in sorted(package.rglob("*.py")):
        for lineno, name in _imports(path):
            if name.split(".")[0] in FORBIDDEN:
                bad.append(f"{path.relative_to(ROOT)}:{lineno} imports {name}")
    return bad


@pytest.mark.parametrize("package", ["grid", "dac"])
def test_pure_layers_import_no_bus(package: str) -> None:
    pkg = ROOT / package
    assert any(pkg.rglob("*.py")), f"{package}/ has no modules"
    assert _violations(pkg) == []


def test_checker_catches_an_upward_import(tmp_path: Path) -> None:
    """The walker itself must be able to fail: a lazy zenoh import inside a function is reported."""
    pkg = tmp_path / "fake"
    pkg.mkdir()
    (pkg / "m.py").write_text("def f():\n    import zenoh.ext\n    from federates import x\n")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        assert len(_violations(pkg)) == 2
    finally:
        ROOT = old

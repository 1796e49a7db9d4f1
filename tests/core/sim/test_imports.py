"""The simulator stays independent of the engine it is used to measure."""

from __future__ import annotations

import ast
from pathlib import Path

import app.core.sim

FORBIDDEN = ("app.core.preprocess", "app.core.transfer")


def imported_modules(path: Path) -> set[str]:
    """Every module a source file imports, at any depth (functions included)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def engine_imports(path: Path) -> list[str]:
    return sorted(
        name
        for name in imported_modules(path)
        for banned in FORBIDDEN
        if name == banned or name.startswith(banned + ".")
    )


def test_no_simulator_module_imports_the_engine() -> None:
    folder = Path(app.core.sim.__file__).parent
    modules = sorted(folder.rglob("*.py"))
    assert len(modules) >= 10
    offenders = {str(p.relative_to(folder)): engine_imports(p) for p in modules if engine_imports(p)}
    assert offenders == {}


def test_the_check_catches_an_engine_import(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text(
        "from app.core import geometry\n"
        "def f():\n"
        "    from app.core.preprocess import grown_from_seeds\n"
        "    import app.core.transfer as t\n"
    )
    assert engine_imports(sample) == [
        "app.core.preprocess",
        "app.core.preprocess.grown_from_seeds",
        "app.core.transfer",
    ]
    sample.write_text("from app.core import transfer\n")
    assert engine_imports(sample) == ["app.core.transfer"]

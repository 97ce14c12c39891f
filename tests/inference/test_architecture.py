"""The inference package is model-agnostic: it never imports bayes_ccr."""

from __future__ import annotations

import ast
from pathlib import Path

import inference

PACKAGE = Path(inference.__file__).resolve().parent


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_inference_never_imports_bayes_ccr() -> None:
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) >= 8  # the walk found the package
    offenders = {
        str(f.relative_to(PACKAGE)): sorted(
            m for m in imported_modules(f) if m.split(".")[0] == "bayes_ccr"
        )
        for f in files
    }
    assert {k: v for k, v in offenders.items() if v} == {}


def test_import_checker_sees_bayes_ccr_imports(tmp_path: Path) -> None:
    """Negative control: the checker flags both import forms."""
    bad = tmp_path / "bad.py"
    bad.write_text("import bayes_ccr.data\nfrom bayes_ccr.metrics import r2\n")
    assert imported_modules(bad) == {"bayes_ccr.data", "bayes_ccr.metrics"}


def test_no_relative_imports_and_init_only_reexports() -> None:
    for f in PACKAGE.rglob("*.py"):
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"relative import in {f.name}"
    init = ast.parse((PACKAGE / "__init__.py").read_text())
    kinds = {type(n).__name__ for n in init.body}
    assert kinds <= {"Expr", "ImportFrom", "Assign"}

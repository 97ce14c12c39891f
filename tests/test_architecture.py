"""The layering of the package: no import circles, and arrows point down.

Read from the source with :mod:`tests.import_graph`, so an import hidden inside
a function counts as much as one at the top of a module.
"""

from __future__ import annotations

from pathlib import Path

from tests.import_graph import cycles, import_graph, package_graph

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bayes_ccr", "inference")

#: Bottom to top; a package may import only packages of lower layers (and its own).
#: docs/architecture.md draws the same list.
LAYERS: tuple[frozenset[str], ...] = tuple(
    frozenset(layer)
    for layer in (
        {
            "bayes_ccr.jsonsafe",
            "bayes_ccr.metrics",
            "bayes_ccr.weather_columns",
            "bayes_ccr.data",
            "inference",
        },
        {"bayes_ccr.forecast", "bayes_ccr.plant"},
        {"bayes_ccr.ccr"},
        {"bayes_ccr.control"},
        {"bayes_ccr.report"},
        {"bayes_ccr.calibration"},
        {"bayes_ccr.fleet"},
        {"bayes_ccr.demo"},
        {"bayes_ccr.commands"},
        {"bayes_ccr.cli", "bayes_ccr"},
    )
)


def layer_of(package: str) -> int:
    for i, layer in enumerate(LAYERS):
        if package in layer:
            return i
    raise KeyError(f"{package} has no layer: add it to LAYERS and docs/architecture.md")


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Package edges that point to the same or a higher layer."""
    return sorted(
        (a, b)
        for a, bs in package_graph(graph).items()
        for b in bs
        if layer_of(b) >= layer_of(a)
    )


def test_no_import_circles() -> None:
    graph = import_graph(ROOT, PACKAGES)
    assert len(graph) > 80  # the walk found the modules
    assert cycles(graph) == []


def test_packages_import_only_lower_layers() -> None:
    graph = import_graph(ROOT, PACKAGES)
    assert upward_imports(graph) == []


def test_checker_finds_a_circle_hidden_in_a_function(tmp_path: Path) -> None:
    """Negative control: a circle through a function-level import is found."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import g\n\ndef f():\n    return g()\n")
    (pkg / "b.py").write_text("def g():\n    from pkg import a\n    return a\n")
    (pkg / "c.py").write_text("from . import a\n")
    (pkg / "d.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import e\n"
    )
    (pkg / "e.py").write_text("import pkg.d\n")
    graph = import_graph(tmp_path, ["pkg"])
    assert graph["pkg.c"] == {"pkg.a"}
    assert graph["pkg.d"] == set()  # annotations only
    assert cycles(graph) == [["pkg.a", "pkg.b"]]


def test_checker_finds_an_upward_import(tmp_path: Path) -> None:
    """Negative control: a domain package importing the CLI layer is reported."""
    for sub, text in {
        "data": "def load():\n    from bayes_ccr.commands.x import fail\n",
        "commands": "",
    }.items():
        d = tmp_path / "bayes_ccr" / sub
        d.mkdir(parents=True)
        (d / "__init__.py").write_text("")
        (d / ("io.py" if sub == "data" else "x.py")).write_text(text)
    (tmp_path / "bayes_ccr" / "__init__.py").write_text("")
    graph = import_graph(tmp_path, ["bayes_ccr"])
    assert upward_imports(graph) == [("bayes_ccr.data", "bayes_ccr.commands")]

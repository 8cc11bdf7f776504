"""The dependency directions of vdyn, read from the source (every ``import``, also inside
functions; ``if TYPE_CHECKING:`` blocks excepted) and checked against the layers of
docs/design.md §1::

    4  vdyn.cli, vdyn.hil, vdyn.__main__   the command and the simulated world
    3  vdyn.gateway                        bus, codec, frame processor, service
    2  vdyn.config                         the configuration file
    1  vdyn.estimator                      the numerics: model, filters, bank, FMU
    0  vdyn.errors, vdyn.extras, vdyn.dbc  the error tree, the extras check, the bus contract

A module imports only from its own layer or lower ones (``vdyn`` itself, the application
package's ``__init__``, counts as layer 4); no package has an import cycle; the estimator does
not read vdyn's version from the application package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# installed package -> its folder in the repository (pyproject's package-dir)
PACKAGE_DIRS = {"vdyn": "vdyn", "vdyn.gateway": "gateway", "vdyn.estimator": "estimator",
                "vdyn.hil": "hil", "vdyn.dbc": "dbc"}
LAYERS = {"vdyn.errors": 0, "vdyn.extras": 0, "vdyn.dbc": 0, "vdyn.estimator": 1,
          "vdyn.config": 2, "vdyn.gateway": 3, "vdyn.hil": 4, "vdyn.cli": 4, "vdyn.__main__": 4,
          "vdyn": 4}


def modules(root: Path = REPO, dirs: dict[str, str] = PACKAGE_DIRS) -> dict[str, Path]:
    """Every module of the distribution: dotted name -> file."""
    found: dict[str, Path] = {}
    for package, folder in dirs.items():
        base = root / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("").parts
            if rel and rel[-1] == "__init__":
                rel = rel[:-1]
            name = ".".join((package, *rel))
            if any(name.startswith(p + ".") and p != package and p.startswith(package)
                   for p in dirs):  # a subpackage mapped from elsewhere is found there
                continue
            found[name] = path
    return found


def _in_type_checking(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return True
    return False


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The vdyn modules ``name`` imports (``from a import b`` is ``a.b`` when that is a module)."""
    tree = ast.parse(path.read_text(), str(path))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if _in_type_checking(node, parents):
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = name.split(".")[: len(name.split(".")) - node.level + is_package]
                base = ".".join([*parts, base] if base else parts)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        out.update(t for t in targets if t == "vdyn" or t.startswith("vdyn."))
    return out


def layer(name: str) -> tuple[int, str]:
    """(layer, package) of a module: the longest prefix in LAYERS."""
    best = max((p for p in LAYERS if name == p or name.startswith(p + ".")), key=len)
    return LAYERS[best], best


def violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for src, targets in sorted(graph.items()):
        ls = layer(src)[0]
        for dst in sorted(targets):
            ld = layer(dst)[0]
            if ld > ls:
                bad.append(f"{src} (layer {ls}) imports {dst} (layer {ld})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def import_graph(root: Path = REPO, dirs: dict[str, str] = PACKAGE_DIRS) -> dict[str, set[str]]:
    mods = modules(root, dirs)
    known = set(mods)
    # a package's own __init__ is imported by each of its modules: that is no dependency
    return {n: {t for t in imports(n, p, known) if not n.startswith(t + ".")}
            for n, p in mods.items()}


GRAPH = import_graph()


def test_every_package_folder_is_read():
    assert {"vdyn.cli", "vdyn.config", "vdyn.errors", "vdyn.gateway.processor",
            "vdyn.estimator.kernels", "vdyn.estimator.fmu.model", "vdyn.hil.plant"} <= set(GRAPH)
    assert "vdyn.estimator.params" in GRAPH["vdyn.config"]


def test_each_module_imports_only_its_layer_and_below():
    assert violations(GRAPH) == []


@pytest.mark.parametrize("package", ["vdyn.estimator", "vdyn.gateway", "vdyn.hil", "vdyn"])
def test_no_import_cycle(package):
    sub = {n: t for n, t in GRAPH.items() if n == package or n.startswith(package + ".")}
    assert cycles(sub) == []


def test_the_estimator_takes_no_version_from_the_application_package():
    for name, path in modules().items():
        if name.startswith("vdyn.estimator"):
            assert "from vdyn import __version__" not in path.read_text(), name


def test_the_checker_finds_an_upward_import_and_a_cycle(tmp_path):
    """The rules above can fail: a tree with an estimator module importing the gateway, and
    two estimator modules importing each other (one inside a function)."""
    (tmp_path / "estimator").mkdir()
    (tmp_path / "gateway").mkdir()
    (tmp_path / "estimator" / "__init__.py").write_text("")
    (tmp_path / "gateway" / "__init__.py").write_text("")
    (tmp_path / "gateway" / "codec.py").write_text("X = 1\n")
    (tmp_path / "estimator" / "a.py").write_text("from vdyn.gateway.codec import X\n"
                                                 "from . import b\n")
    (tmp_path / "estimator" / "b.py").write_text("def f():\n    from vdyn.estimator import a\n")
    (tmp_path / "estimator" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from vdyn.gateway import codec\n")
    graph = import_graph(tmp_path, {"vdyn.estimator": "estimator", "vdyn.gateway": "gateway"})
    assert violations(graph) == ["vdyn.estimator.a (layer 1) imports vdyn.gateway.codec (layer 3)"]
    assert cycles(graph) == [["vdyn.estimator.a", "vdyn.estimator.b"]]

"""The layout is the architecture: each package imports only the layers below it.

The allowed edges are those of ``docs/architecture.md``; every ``import`` in the
sources (module level and inside functions alike) is checked, so a new edge must be
added there and here on purpose.

Import cycles among the project's modules: a cycle of module-level imports (those that
run when the module is imported: at the top, in a class body, under ``try`` or ``if``,
but not under ``if TYPE_CHECKING:``) always fails, since it makes the import order
matter and a partially initialised module visible. Imports inside functions are the
project's lazy imports; they run when every module is complete, so they may close a
cycle, but only through an edge declared in :data:`LAZY_BACK_EDGES` with its reason, so
that no such cycle appears unnoticed. The package a module belongs to, which Python
imports first, is not an edge: only what an ``import`` statement names.
"""

from __future__ import annotations

import ast
import functools
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: folder -> import name prefix (pyproject's package-dir)
FOLDERS = {"scorpio": "scorpio", "fmu": "scorpio.fmu", "controllers": "scorpio.controllers",
           "pipeline": "scorpio.pipeline", "data": "scorpio.data"}

BASE = {"scorpio.errors", "scorpio.config", "scorpio.data"}
LOW = BASE | {"scorpio.fmu", "scorpio.controllers", "scorpio.pipeline.metrics",
              "scorpio.pipeline.output"}
#: package -> what it may import (besides itself)
ALLOWED: dict[str, set[str]] = {
    "scorpio.errors": set(),
    "scorpio.config": {"scorpio.errors"},
    "scorpio.data": set(),
    # the package re-exports the public API (issue 24: scorpio/api.py, imported lazily)
    "scorpio": {"scorpio.api"},
    "scorpio.fmu": BASE,
    "scorpio.controllers": BASE | {"scorpio.fmu"},
    "scorpio.pipeline.metrics": BASE,
    "scorpio.pipeline.output": {"scorpio.errors"},
    "scorpio.pipeline.logs": BASE | {"scorpio.fmu", "scorpio.pipeline.output"},
    "scorpio.pipeline.sim": LOW | {"scorpio.pipeline.logs"},
    "scorpio.pipeline.reanalysis": LOW | {"scorpio.pipeline.logs", "scorpio.pipeline.sim"},
    "scorpio.pipeline.batch": LOW | {"scorpio.pipeline.logs", "scorpio.pipeline.sim"},
    "scorpio.pipeline.tuning": LOW | {"scorpio.pipeline.logs", "scorpio.pipeline.sim",
                                      "scorpio.pipeline.batch"},
    "scorpio.pipeline.identify": LOW | {"scorpio.pipeline.logs", "scorpio.pipeline.sim",
                                        "scorpio.pipeline.reanalysis",
                                        "scorpio.pipeline.batch"},
    "scorpio.pipeline.analysis": LOW | {"scorpio.pipeline.logs", "scorpio.pipeline.sim",
                                        "scorpio.pipeline.batch", "scorpio.pipeline.tuning"},
    # the public API a script imports (issue 24): above every library package, below the
    # command line, whose commands call it
    "scorpio.api": LOW | {"scorpio.pipeline.logs", "scorpio.pipeline.sim",
                          "scorpio.pipeline.reanalysis", "scorpio.pipeline.batch",
                          "scorpio.pipeline.tuning", "scorpio.pipeline.identify",
                          "scorpio.pipeline.analysis"},
    "scorpio.pipeline.cli": {"*"},
    # the package itself re-exports the runner's simulate (lazily) and runs the CLI
    "scorpio.pipeline": {"scorpio.pipeline.sim", "scorpio.pipeline.cli"},
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    prefix = FOLDERS[rel.parts[0]]
    parts = list(rel.with_suffix("").parts[1:])
    if parts and parts[-1] == "__init__":
        parts.pop()
    return ".".join([prefix, *parts])


def _package(module: str) -> str:
    """The ALLOWED key that owns ``module`` (longest prefix)."""
    best = ""
    for key in ALLOWED:
        if (module == key or module.startswith(key + ".")) and len(key) > len(best):
            best = key
    return best


def _from_name(node: ast.ImportFrom, path: Path, module: str) -> str:
    """The absolute module name of ``from NAME import ...`` in ``module``."""
    if not node.level:
        return node.module or ""
    # relative: resolve against this module's package
    base = module.split(".")
    is_pkg = path.name == "__init__.py"
    base = base[: len(base) - node.level + (1 if is_pkg else 0)]
    return ".".join(base + ([node.module] if node.module else []))


@functools.cache
def _tree(path: Path) -> ast.Module:
    """The parsed source (parsed once for every check of the session)."""
    return ast.parse(path.read_text(), str(path))


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    tree = _tree(path)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            name = _from_name(node, path, module)
            out.append((node.lineno, name))
            # `from scorpio.pipeline import sim` imports the subpackage
            out += [(node.lineno, f"{name}.{a.name}") for a in node.names
                    if f"{name}.{a.name}".startswith("scorpio.pipeline.")]
    return [(n, m) for n, m in out if m == "scorpio" or m.startswith("scorpio.")]


def _sources() -> list[Path]:
    files = []
    for folder in FOLDERS:
        files += [p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts]
    return sorted(files)


def test_every_source_belongs_to_a_declared_package():
    unknown = [str(p.relative_to(ROOT)) for p in _sources() if not _package(_module_name(p))]
    assert not unknown, f"add these to ALLOWED and docs/architecture.md: {unknown}"


def test_dependencies_point_one_way():
    bad = []
    for path in _sources():
        module = _module_name(path)
        own = _package(module)
        allowed = ALLOWED[own]
        for line, target in _imports(path, module):
            if "*" in allowed or target == "scorpio":
                continue
            tpkg = _package(target)
            if tpkg == own or (target.startswith(own + ".") and own != "scorpio"):
                continue
            if tpkg in allowed or any(target == a or target.startswith(a + ".")
                                      for a in allowed):
                continue
            # `import scorpio.pipeline` alone only names the namespace
            if target == "scorpio.pipeline" and own.startswith("scorpio.pipeline."):
                continue
            bad.append(f"{path.relative_to(ROOT)}:{line}: {own} imports {target}")
    assert not bad, "\n".join(bad)


def test_nothing_imports_the_command_line():
    bad = []
    for path in _sources():
        module = _module_name(path)
        if module.startswith("scorpio.pipeline.cli") or module == "scorpio.pipeline.__main__":
            continue
        bad += [f"{path.relative_to(ROOT)}:{n}" for n, t in _imports(path, module)
                if t.startswith("scorpio.pipeline.cli")]
    assert not bad, bad


def test_pipeline_top_level_holds_packages_and_few_modules():
    modules = sorted(p.stem for p in (ROOT / "pipeline").glob("*.py"))
    assert set(modules) <= {"__init__", "__main__", "metrics", "output"}, modules
    for d in (ROOT / "pipeline").iterdir():
        if d.is_dir() and d.name != "__pycache__":
            init = d / "__init__.py"
            assert init.is_file(), f"{d}: not a package"
            doc = ast.get_docstring(ast.parse(init.read_text())) or ""
            assert "May import" in doc, f"{init}: the docstring must say what it may import"


@pytest.mark.parametrize("package", ["scorpio.controllers", "scorpio.fmu"])
def test_controllers_and_fmu_never_import_the_pipeline(package):
    folder = ROOT / {"scorpio.controllers": "controllers", "scorpio.fmu": "fmu"}[package]
    for path in folder.rglob("*.py"):
        for line, target in _imports(path, _module_name(path)):
            assert not target.startswith("scorpio.pipeline"), f"{path}:{line}: {target}"


def test_every_subpackage_is_in_pyproject():
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {_module_name(p.parent / "__init__.py") for p in _sources()
             if p.name == "__init__.py"}
    assert found <= listed, f"missing in pyproject.toml packages: {sorted(found - listed)}"


# ----------------------------------------------------------------------------- cycles

#: Imports inside functions that may close a cycle: (importer, imported) -> why.
LAZY_BACK_EDGES: dict[tuple[str, str], str] = {
    ("scorpio.controllers.array", "scorpio.controllers"):
        "make_controller_array falls back to the package's scalar factory "
        "(build_controller), which imports the controllers that import array",
    ("scorpio.pipeline.sim.rundir", "scorpio.pipeline.sim.runner"):
        "RunDir.result reads a run directory back as the runner's RunResult, and the "
        "runner writes its run directory through RunDir (both on use)",
}


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _import_edges(path: Path, module: str, modules: set[str]) -> list[tuple[int, str, bool]]:
    """``(line, imported project module, at module level)`` for each import in ``path``.

    ``from P import X`` imports the module ``P.X`` if there is one, else ``P``.
    """
    out: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                continue
            inner = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                   ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((child.lineno, a.name, top) for a in child.names
                           if a.name in modules)
            elif isinstance(child, ast.ImportFrom):
                name = _from_name(child, path, module)
                for a in child.names:
                    target = f"{name}.{a.name}" if f"{name}.{a.name}" in modules else name
                    if target in modules:
                        out.append((child.lineno, target, top))
            visit(child, inner)

    visit(_tree(path), True)
    return [(n, t, top) for n, t, top in out if t != module]


def _graph(module_level_only: bool) -> tuple[dict[str, set[str]], dict[tuple[str, str], str]]:
    """The import graph ``module -> imported modules`` and where each edge is written."""
    paths = {_module_name(p): p for p in _sources()}
    graph: dict[str, set[str]] = {m: set() for m in paths}
    where: dict[tuple[str, str], str] = {}
    for module, path in paths.items():
        for line, target, top in _import_edges(path, module, set(paths)):
            if module_level_only and not top:
                continue
            graph[module].add(target)
            where.setdefault((module, target), f"{path.relative_to(ROOT)}:{line}")
    return graph, where


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle of ``graph`` (``[a, b, ..., a]``), or ``[]`` if it has none."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return []


def _describe(cycle: list[str], where: dict[tuple[str, str], str]) -> str:
    # graphlib lists a cycle against the edges' direction: node i is imported by node i+1
    steps = [f"{b} imports {a} ({where[(b, a)]})" for a, b in zip(cycle, cycle[1:], strict=False)]
    return "import cycle:\n  " + "\n  ".join(steps)


def test_no_import_cycle_at_module_level():
    graph, where = _graph(module_level_only=True)
    cycle = _cycle(graph)
    assert not cycle, _describe(cycle, where)


def test_lazy_import_cycles_only_through_declared_edges():
    graph, where = _graph(module_level_only=False)
    stale = [edge for edge in LAZY_BACK_EDGES if edge not in where]
    assert not stale, f"LAZY_BACK_EDGES names imports that no longer exist: {stale}"
    for importer, imported in LAZY_BACK_EDGES:
        graph[importer].discard(imported)
    cycle = _cycle(graph)
    assert not cycle, (_describe(cycle, where) + "\nbreak it, or declare the lazy import "
                       "that closes it in LAZY_BACK_EDGES with its reason")


def test_the_cycle_check_sees_a_cycle():
    """The checks above would pass on a graph they cannot read: this one they must."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    where = {("a", "b"): "a.py:1", ("b", "c"): "b.py:1", ("c", "a"): "c.py:1",
             ("d", "a"): "d.py:1"}
    cycle = _cycle(graph)
    assert sorted(set(cycle)) == ["a", "b", "c"]
    text = _describe(cycle, where)
    assert text.count("imports") == 3 and all(f"{m}.py:1" in text for m in "abc")
    graph_top, _ = _graph(module_level_only=True)
    readers = "scorpio.pipeline.logs.readers"
    assert f"{readers}.base" in graph_top[f"{readers}.formats"]  # an edge it must see

"""The layout is the architecture: each package imports only the layers below it.

The allowed edges are those of ``docs/architecture.md``; every ``import`` in the
sources (module level and inside functions alike) is checked, so a new edge must be
added there and here on purpose.
"""

from __future__ import annotations

import ast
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
    "scorpio": set(),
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


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module.split(".")
                is_pkg = path.name == "__init__.py"
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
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

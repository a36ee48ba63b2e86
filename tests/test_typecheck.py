"""The public API type-checks: mypy on ``[tool.mypy] files`` of ``pyproject.toml``.

mypy cannot follow the editable install's import hook (setuptools' finder for
pyproject's ``package-dir``: ``scorpio.pipeline`` is the folder ``pipeline/``), and run on
the folders themselves it would name the modules ``pipeline.sim.runner`` and see none of
the ``scorpio.*`` imports. So the test lays out the import names as a tree of symbolic
links in a temporary folder (``scorpio/`` holding the links to ``pipeline/``,
``controllers/``, ...), runs mypy on the listed files' module names there with the
project's configuration, and fails with mypy's report, its paths mapped back to the
checkout. The cache is in the temporary folder too: nothing is written in the checkout.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from scorpio.config import load_toml

ROOT = Path(__file__).resolve().parents[1]


def _package_dirs() -> dict[str, str]:
    """Import package -> folder of the checkout (pyproject's ``package-dir``)."""
    return load_toml(ROOT / "pyproject.toml")["tool"]["setuptools"]["package-dir"]


def _module(path: str, package_dir: dict[str, str]) -> str:
    """The import name of a checkout file such as ``pipeline/sim/runner.py``."""
    parts = list(Path(path).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    # the longest folder mapping first: "scorpio" maps the folder scorpio/ itself
    for package, folder in sorted(package_dir.items(), key=lambda kv: -len(kv[1])):
        n = len(Path(folder).parts)
        if tuple(parts[:n]) == Path(folder).parts:
            return ".".join([package, *parts[n:]])
    raise AssertionError(f"{path}: not in any package of pyproject's package-dir")


def _link_tree(dest: Path, package_dir: dict[str, str]) -> Path:
    """``dest/scorpio/...`` laid out by import name, made of links into the checkout."""
    top = dest / "scorpio"
    top.mkdir(parents=True)
    subpackages = {p.split(".", 1)[1]: f for p, f in package_dir.items() if "." in p}
    for entry in (ROOT / package_dir["scorpio"]).iterdir():
        if entry.name != "__pycache__":
            (top / entry.name).symlink_to(entry)
    for name, folder in subpackages.items():
        (top / name).symlink_to(ROOT / folder, target_is_directory=True)
    return top


def test_module_names_follow_package_dir():
    package_dir = _package_dirs()
    assert _module("pipeline/sim/runner.py", package_dir) == "scorpio.pipeline.sim.runner"
    assert _module("controllers/__init__.py", package_dir) == "scorpio.controllers"
    assert _module("scorpio/errors.py", package_dir) == "scorpio.errors"


def test_the_public_api_type_checks(tmp_path: Path) -> None:
    pytest.importorskip("mypy", reason="mypy is in the test extra")
    config = load_toml(ROOT / "pyproject.toml")
    package_dir = config["tool"]["setuptools"]["package-dir"]
    files = config["tool"]["mypy"]["files"]
    missing = [f for f in files if not (ROOT / f).is_file()]
    assert not missing, f"[tool.mypy] files names files that do not exist: {missing}"
    top = _link_tree(tmp_path / "tree", package_dir)
    args = [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
            "--cache-dir", str(tmp_path / "cache"), "--no-error-summary",
            "--hide-error-context", "--no-pretty"]
    for f in files:
        args += ["-m", _module(f, package_dir)]
    env = {**os.environ, "MYPYPATH": str(top.parent)}
    p = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, env=env,
                       timeout=300)
    report = p.stdout + p.stderr
    # the tree's paths back to the checkout's
    for name, folder in sorted(package_dir.items(), key=lambda kv: -len(kv[0])):
        linked = top.parent / name.replace(".", "/")
        for shown in (str(linked), str(linked.relative_to(tmp_path))):
            report = report.replace(shown + "/", folder + "/")
    assert p.returncode == 0, f"mypy on [tool.mypy] files:\n{report}"

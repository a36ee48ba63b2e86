"""A regular (non-editable) install hashes the same code as the editable one.

``code_version`` (:mod:`scorpio.pipeline.batch.spec`) is what ``--resume`` trusts to
reuse a run; it is read from the installed package, so a wheel installed into a fresh
venv must give the same files under the same names, ``scorpio/config.py`` and
``scorpio/errors.py`` among them (they dropped out when the hash walked a checkout), and
the same hash. The wheel is built from a copy of the sources (the build writes
``build/`` and an egg-info next to them, which the checkout must not get) without build
isolation, and installed with ``--no-deps`` into a venv that sees this venv's
site-packages for the dependencies: offline and fast.
"""

from __future__ import annotations

import json
import shutil
import site
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

import scorpio
from scorpio.config import load_toml
from scorpio.pipeline.batch.spec import code_files, code_version

ROOT = Path(__file__).resolve().parents[1]
#: what the wheel is built from: pyproject's package-dir folders and the metadata
SOURCES = ("scorpio", "controllers", "pipeline", "fmu", "data")

_PROBE = """
import hashlib, json, scorpio
from scorpio.pipeline.batch.spec import code_files, code_version
files = code_files()
print(json.dumps({"file": scorpio.__file__, "version": scorpio.__version__,
                  "code_version": code_version("fmu"),
                  "files": {n: hashlib.sha256(b).hexdigest() for n, b in files.items()}}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """What the probe reports from a wheel of this checkout, installed into a fresh venv."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for folder in SOURCES:
        shutil.copytree(ROOT / folder, src / folder,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w",
                    str(tmp / "dist"), str(src)], check=True, capture_output=True, cwd=tmp)
    wheel = next((tmp / "dist").glob("scorpio_anc-*.whl"))

    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = Path(sysconfig.get_path("purelib", vars={"base": str(env_dir),
                                                       "platbase": str(env_dir)}))
    # this venv's site-packages as a path entry only: its .pth files (the editable
    # install's import hook among them) are not run from there
    (purelib / "_parent_site.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([*pip, "--python", str(python), "install", "--no-deps", "--no-index",
                    str(wheel)], check=True, capture_output=True, cwd=tmp)
    # cwd: a folder without a scorpio/ in it, so only the installed package is found
    p = subprocess.run([str(python), "-c", _PROBE], capture_output=True, text=True,
                       cwd=tmp, env={"PATH": "/usr/bin:/bin"})
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    out["purelib"] = str(purelib)
    return out


def test_the_wheel_is_a_regular_install(installed: dict) -> None:
    assert Path(installed["file"]).is_relative_to(installed["purelib"]), installed["file"]
    assert not Path(installed["file"]).is_relative_to(ROOT)


def test_a_wheel_hashes_the_same_files_as_the_editable_install(installed: dict) -> None:
    import hashlib

    here = {n: hashlib.sha256(b).hexdigest() for n, b in code_files().items()}
    assert {"scorpio/config.py", "scorpio/errors.py", "scorpio/pipeline/batch/spec.py",
            "scorpio/fmu/variables.toml", "scorpio/data/controllers/anc.toml"} <= set(here)
    missing = sorted(set(here) - set(installed["files"]))
    extra = sorted(set(installed["files"]) - set(here))
    assert not missing and not extra, f"only editable: {missing}; only in the wheel: {extra}"
    assert installed["files"] == here
    assert installed["code_version"] == code_version("fmu")


def test_the_version_is_the_one_in_pyproject(installed: dict) -> None:
    written = load_toml(ROOT / "pyproject.toml")["project"]["version"]
    assert scorpio.__version__ == written == installed["version"]
    # and written nowhere else in the sources
    for path in (ROOT / "scorpio").rglob("*.py"):
        assert f'"{written}"' not in path.read_text(), path

"""scorpio.pipeline.output: atomic files, directory replacement, tables."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from scorpio.pipeline import output as O


def test_atomic_path_keeps_previous_file_on_error(tmp_path: Path):
    f = tmp_path / "a.json"
    f.write_text("old")
    with pytest.raises(RuntimeError), O.atomic_path(f) as tmp:
        assert tmp.suffix == ".json" and tmp.name.startswith(".")
        tmp.write_text("half")
        raise RuntimeError
    assert f.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_write_json_atomic_formats_numpy_and_nan(tmp_path: Path):
    import numpy as np

    p = O.write_json_atomic(tmp_path / "m.json", {"a": np.float64(1.5), "b": float("nan"),
                                                  "c": np.arange(2)}, durable=True)
    assert p.read_text() == '{\n  "a": 1.5,\n  "b": null,\n  "c": [\n    0,\n    1\n  ]\n}\n'


def _tree(d: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in d.iterdir()}


def test_replace_dir_swaps_whole_directories(tmp_path: Path):
    out, new = tmp_path / "run", tmp_path / ".run.partial-1"
    out.mkdir()
    (out / "old.txt").write_text("old")
    new.mkdir()
    (new / "new.txt").write_text("new")
    O.replace_dir(new, out)
    assert _tree(out) == {"new.txt": "new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    # no directory there yet: a plain rename
    new2 = tmp_path / ".other.partial-1"
    new2.mkdir()
    O.replace_dir(new2, tmp_path / "other")
    assert (tmp_path / "other").is_dir() and not new2.exists()


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


def test_aside_left_by_a_kill_is_restored_when_the_name_is_missing(tmp_path: Path):
    """The fallback path (no atomic exchange) killed between its two renames."""
    out = tmp_path / "run"
    aside = tmp_path / f".run.old-{_dead_pid()}"
    aside.mkdir()
    (aside / "old.txt").write_text("old")
    assert O.recover_dir(out) == aside
    assert _tree(out) == {"old.txt": "old"} and not aside.exists()


def test_stale_aside_is_removed_when_the_name_exists(tmp_path: Path):
    out = tmp_path / "run"
    out.mkdir()
    aside = tmp_path / f".run.old-{_dead_pid()}"
    aside.mkdir()
    live = tmp_path / f".run.old-{os.getpid()}"  # a running process's: left alone
    live.mkdir()
    assert O.recover_dir(out) is None
    assert out.is_dir() and not aside.exists() and live.exists()


def test_replace_dir_fallback_without_exchange(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(O, "_exchange", lambda a, b: False)
    out, new = tmp_path / "run", tmp_path / ".run.partial-1"
    out.mkdir()
    (out / "old.txt").write_text("old")
    new.mkdir()
    (new / "new.txt").write_text("new")
    O.replace_dir(new, out)
    assert _tree(out) == {"new.txt": "new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_tables():
    rows = [["a", "b|c"], ["x\ny", 1.5]]
    assert O.markdown_table(rows) == "| a | b\\|c |\n| --- | --- |\n| x y | 1.5 |"
    assert O.markdown_table(rows, compact_rule=True).splitlines()[1] == "|---|---|"
    assert O.html_table([["h"], ["**1**"], ["<"]]) == (
        "<table>\n<tr><th>h</th></tr>\n<tr><td><b>1</b></td></tr>\n<tr><td>&lt;</td></tr>"
        "\n</table>")

"""scorpio.pipeline.output: atomic files, directory replacement, tables."""

from __future__ import annotations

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


def _old_and_new(tmp_path: Path) -> tuple[Path, Path]:
    out, new = tmp_path / "run", tmp_path / ".run.partial-1"
    for d, text in ((out, "old"), (new, "new")):
        d.mkdir()
        (d / f"{text}.txt").write_text(text)
    return new, out


def test_replace_dir_swaps_whole_directories(tmp_path: Path):
    new, out = _old_and_new(tmp_path)
    O.replace_dir(new, out)
    assert _tree(out) == {"new.txt": "new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    # no directory there yet: a plain rename
    new2 = tmp_path / ".other.partial-1"
    new2.mkdir()
    O.replace_dir(new2, tmp_path / "other")
    assert (tmp_path / "other").is_dir() and not new2.exists()


def test_aside_left_by_a_kill_is_restored_when_the_name_is_missing(tmp_path: Path):
    """The fallback path (no atomic exchange) killed between its two renames."""
    out = tmp_path / "run"
    aside = tmp_path / ".run.old"
    aside.mkdir()
    (aside / "old.txt").write_text("old")
    assert O.recover_dir(out) == aside
    assert _tree(out) == {"old.txt": "old"} and not aside.exists()


def test_stale_aside_is_removed_when_the_name_exists(tmp_path: Path):
    out = tmp_path / "run"
    out.mkdir()
    (tmp_path / ".run.old").mkdir()
    assert O.recover_dir(out) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_replace_dir_fallback_without_exchange(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(O, "_exchange", lambda a, b: False)
    new, out = _old_and_new(tmp_path)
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


_KILLED_BETWEEN_RENAMES = """
import os, signal, sys
from pathlib import Path
from scorpio.pipeline import output as O

O._exchange = lambda a, b: False        # the fallback: two renames
real, calls = os.replace, []


def replace(a, b):
    calls.append(a)
    if len(calls) == 2:                  # the old one is aside, the new one not in yet
        os.kill(os.getpid(), signal.SIGKILL)
    return real(a, b)


os.replace = replace
O.replace_dir(Path(sys.argv[1]), Path(sys.argv[2]))
"""


def test_a_kill_between_the_two_renames_leaves_the_old_directory(tmp_path: Path):
    new, out = _old_and_new(tmp_path)
    proc = subprocess.run([sys.executable, "-c", _KILLED_BETWEEN_RENAMES, str(new), str(out)])
    assert proc.returncode == -9
    assert not out.exists()                      # what the kill left: the name missing
    with O.atomic_dir(out) as tmp:               # the next writer restores it first
        assert _tree(out) == {"old.txt": "old"}
        (tmp / "newer.txt").write_text("newer")
    assert _tree(out) == {"newer.txt": "newer"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.partial-1", "run"]

"""How every command writes its files: atomic files, atomic directory replacement, tables.

One module so that every command (``simulate``, ``reanalyze``, ``compare``, ``paper``,
``decode``, ``batch``, ``check``) writes the same way:

* :func:`atomic_path`, :func:`write_text_atomic`, :func:`write_bytes_atomic`,
  :func:`write_json_atomic` — a file is written under a hidden temporary name beside its
  final name (``.NAME.partial-PID.SUFFIX``) and renamed when complete, so a reader never
  sees half a file under the final name; on any error the temporary file is removed and a
  previous file of that name is left as it was.
* :func:`atomic_dir` — a directory written under a hidden temporary name and put in
  place by :func:`replace_dir` when complete.
* :func:`replace_dir` — a finished directory takes the place of an existing one so that a
  kill at any moment leaves either the old or the new directory under the name (see its
  docstring for how), and :func:`recover_dir` restores a directory left aside by a kill.
* :func:`markdown_table`, :func:`html_table` — rows of strings as a table.
* :func:`to_jsonable` — numpy values and non-finite floats made fit for JSON.

It may import only the standard library, numpy/pandas and :mod:`scorpio.errors`, so
every subpackage of :mod:`scorpio.pipeline` can use it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import html
import json
import math
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------


def temporary_name(path: Path, kind: str = "partial") -> Path:
    """The hidden temporary name beside ``path``: ``.STEM.KIND-PID.SUFFIX``.

    The suffix is kept because python-can and matplotlib choose a format by it.
    """
    path = Path(path)
    return path.with_name(f".{path.stem}.{kind}-{os.getpid()}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: Path, *, durable: bool = False, parents: bool = False
                ) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    The temporary name keeps ``path``'s suffix (python-can picks writers by suffix).
    On an exception the temporary file is removed and nothing new exists under ``path``
    (a previous file of that name is left as it was).

    Parameters
    ----------
    path : Path
        The final file name.
    durable : bool
        Flush the file to disk (``fsync``) before the rename, so that it survives a power
        cut, not only a kill.
    parents : bool
        Create ``path``'s missing parent folders first.

    Yields
    ------
    Path
        Where to write.
    """
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        yield tmp
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError, IsADirectoryError):
            tmp.unlink()
        raise


def write_bytes_atomic(path: Path, data: bytes, *, durable: bool = False,
                       parents: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`); return ``path``."""
    path = Path(path)
    with atomic_path(path, durable=durable, parents=parents) as tmp:
        tmp.write_bytes(data)
    return path


def write_text_atomic(path: Path, text: str, *, durable: bool = False, parents: bool = False,
                      encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`); return ``path``."""
    return write_bytes_atomic(path, text.encode(encoding), durable=durable, parents=parents)


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats for ``json.dump`` (NaN → null)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json_atomic(path: Path, obj: Any, *, indent: int = 2, sort_keys: bool = False,
                      durable: bool = False, parents: bool = False) -> Path:
    """Write ``obj`` as JSON (after :func:`to_jsonable`, one trailing newline) atomically.

    Raises ``OSError`` (disk full, permission, ...) after removing the temporary file;
    a previous file under ``path`` is left as it was.
    """
    text = json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys) + "\n"
    return write_text_atomic(path, text, durable=durable, parents=parents)


# --------------------------------------------------------------------------------------
# Directories
# --------------------------------------------------------------------------------------

_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names ``a`` and ``b`` in one atomic step (Linux ``renameat2`` with
    ``RENAME_EXCHANGE``); False where the system or file system does not offer it.

    The standard library has no binding for it (``os.rename`` is ``rename(2)``), hence
    ctypes.
    """
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _aside_name(out: Path) -> Path:
    return out.parent / f".{out.name}.old-{os.getpid()}"


def _asides(out: Path) -> list[Path]:
    """Directories left aside for ``out`` by :func:`replace_dir` (``.NAME.old-PID``)."""
    if not out.parent.is_dir():
        return []
    prefix = f".{out.name}.old-"
    found = []
    for p in out.parent.iterdir():
        if p.name.startswith(prefix) and p.name[len(prefix):].isdigit():
            found.append(p)
    return sorted(found, key=lambda p: p.stat(follow_symlinks=False).st_mtime_ns)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover_dir(out: Path) -> Path | None:
    """Restore the directory ``out`` if a kill during :func:`replace_dir` left it aside.

    Only on systems without an atomic exchange (:func:`replace_dir`) can a kill leave the
    old directory under ``.NAME.old-PID`` and nothing under ``NAME``: when ``out`` is
    missing, the most recent aside of a process that no longer runs is renamed back. When
    ``out`` exists, asides of processes that no longer run are removed (they hold a
    directory that was replaced). Asides of running processes are left alone.

    Returns
    -------
    Path or None
        The aside that was restored, or None.
    """
    out = Path(out)
    stale = [p for p in _asides(out) if not _alive(int(p.name.rsplit("-", 1)[1]))]
    restored = None
    if stale and not os.path.lexists(out):
        restored = stale.pop()
        os.rename(restored, out)
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return restored


def replace_dir(tmp: Path, out: Path) -> None:
    """Move the finished directory ``tmp`` to ``out``, replacing whatever is there.

    Guarantee: a kill (or power cut, or error) at any moment leaves either the old or the
    new directory under ``out``, never neither and never a mixture.

    * Where the file system offers it (Linux ≥ 3.15: ext4, xfs, btrfs, tmpfs, ...) the two
      names are exchanged in one atomic ``renameat2(RENAME_EXCHANGE)``, then the old
      directory, now under ``tmp``'s hidden name, is removed.
    * Elsewhere (a rename cannot replace a non-empty directory) the old directory is
      renamed aside to ``.NAME.old-PID`` only now that the new one is complete, and the new
      one renamed in right after. A kill between those two renames leaves the old
      directory aside: :func:`recover_dir`, which runs at the start of every
      :func:`replace_dir` (and of the commands that write a run directory), renames it
      back when ``out`` is missing.

    Parameters
    ----------
    tmp : Path
        The complete new directory (a hidden name beside ``out``).
    out : Path
        The final name.
    """
    tmp, out = Path(tmp), Path(out)
    recover_dir(out)
    if not os.path.lexists(out):
        os.rename(tmp, out)
        return
    if _exchange(tmp, out):
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        return
    trash = _aside_name(out)
    os.replace(out, trash)
    try:
        os.replace(tmp, out)
    except BaseException:
        os.replace(trash, out)  # the new one could not take the name: the old one back
        raise
    shutil.rmtree(trash, ignore_errors=True)


@contextlib.contextmanager
def atomic_dir(out: Path, kind: str = "partial") -> Iterator[Path]:
    """Yield a new empty hidden directory beside ``out`` (``.NAME.KIND-PID``); when the
    block ends without an exception it takes ``out``'s place (:func:`replace_dir`),
    otherwise it is removed and ``out`` is left as it was.

    ``out``'s parent is created. ``OSError`` (permission, disk full) is raised as is,
    after the temporary directory is removed: callers turn it into their one-line error.
    """
    out = Path(out)
    tmp = out.parent / f".{out.name}.{kind}-{os.getpid()}"
    out.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(out)  # a directory left aside by a kill during a previous replacement
    if os.path.lexists(tmp):
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# --------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------


def _md_cell(s: Any) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[Sequence[Any]], *, align: str | None = None,
                   compact_rule: bool = False) -> str:
    """Rows as a Markdown table: the first row is the header; cells are ``str()``-ed,
    ``|`` escaped and line breaks made spaces. No trailing newline.

    Parameters
    ----------
    rows : sequence of sequences
        Header, then the body rows.
    align : str, optional
        One letter per column, ``l`` (default) or ``r`` (right-aligned: ``---:``).
    compact_rule : bool
        Write the header rule as ``|---|---|`` instead of ``| --- | --- |`` (the same
        table to a Markdown reader; kept so that files whose bytes are compared across
        versions, such as ``scorpio check --markdown``, do not change).
    """
    head, *body = rows
    marks = ["---:" if a == "r" else "---" for a in (align or "l" * len(head))]
    if len(marks) != len(head):
        raise ValueError(f"align {align!r}: one letter per column ({len(head)})")
    rule = ("|" + "".join(f"{m}|" for m in marks) if compact_rule
            else "| " + " | ".join(marks) + " |")
    lines = ["| " + " | ".join(_md_cell(c) for c in head) + " |", rule]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def html_table(rows: Sequence[Sequence[Any]]) -> str:
    """Rows as an HTML table: the first row is the header; cells are escaped, and a cell
    written ``**x**`` (Markdown bold) becomes ``<b>x</b>``."""
    def cell(tag: str, c: Any) -> str:
        c = str(c)
        if c.startswith("**") and c.endswith("**") and len(c) > 4:
            return f"<{tag}><b>{html.escape(c[2:-2])}</b></{tag}>"
        return f"<{tag}>{html.escape(c)}</{tag}>"

    head, *body = rows
    out = ["<table>", "<tr>" + "".join(cell("th", c) for c in head) + "</tr>"]
    out += ["<tr>" + "".join(cell("td", c) for c in row) + "</tr>" for row in body]
    out.append("</table>")
    return "\n".join(out)


__all__ = ["atomic_dir", "atomic_path", "html_table", "markdown_table", "recover_dir",
           "replace_dir", "temporary_name", "to_jsonable", "write_bytes_atomic",
           "write_json_atomic", "write_text_atomic"]

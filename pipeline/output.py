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
* :func:`claim_output` — the output policy every command applies to its ``--out``
  (``docs/cli.md``): it creates the directory, or reuses one that it wrote itself (the
  marker file ``.scorpio-output`` names the command), and refuses any other non-empty
  directory (or one whose marker scorpio did not write), a file or a symbolic link; an
  input is never inside the output.
* :func:`claim_file`, :func:`output_file` — the same policy for an option that writes one
  file (``plot --out``, ``simulate --output-file``, ``check --junit``, ...): a file is
  scorpio's while its sidecar ``.NAME.scorpio-output`` holds the hash of its bytes; a
  user's file, a read-only file, a link, a path inside a run directory or an input is
  refused; the write is atomic and never follows a link.
* :func:`safe_name`, :func:`inside` — names taken from data (DBC messages, batch
  variants, scenarios, logs) become file names that stay inside the output.
* :func:`markdown_table`, :func:`html_table` — rows of strings as a table.
* :func:`to_jsonable` — numpy values and non-finite floats made fit for JSON.

It may import only the standard library, numpy/pandas and :mod:`scorpio.errors`, so
every subpackage of :mod:`scorpio.pipeline` can use it.
"""

from __future__ import annotations

import base64
import contextlib
import ctypes
import errno
import functools
import hashlib
import html
import json
import math
import os
import re
import secrets
import shutil
import stat
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from scorpio.errors import ConfigError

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


@functools.lru_cache(maxsize=1)
def _renameat2() -> Any:
    """The C library's ``renameat2``, or None (not Linux, or a C library without it)."""
    try:
        return ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return None


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names ``a`` and ``b`` in one atomic step (Linux ``renameat2`` with
    ``RENAME_EXCHANGE``); False where the system or file system does not offer it.

    The standard library has no binding for it (``os.rename`` is ``rename(2)``), hence
    ctypes.
    """
    fn = _renameat2()
    if fn is None:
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
    """Where :func:`replace_dir`'s fallback moves the old directory: ``.NAME.old``.

    One fixed name, so that :func:`recover_dir` costs one ``lstat`` per directory written
    (a batch writes thousands beside each other; listing their folder each time would
    not scale).
    """
    return out.parent / f".{out.name}.old"


def recover_dir(out: Path) -> Path | None:
    """Restore the directory ``out`` if a kill during :func:`replace_dir` left it aside.

    Only on systems without an atomic exchange (:func:`replace_dir`) can a kill leave the
    old directory under ``.NAME.old`` and nothing under ``NAME``: then it is renamed back.
    When ``out`` exists, a leftover ``.NAME.old`` holds a directory that was replaced and
    is removed.

    Returns
    -------
    Path or None
        The aside that was restored, or None.
    """
    out = Path(out)
    aside = _aside_name(out)
    if not os.path.lexists(aside):
        return None
    if os.path.lexists(out):
        shutil.rmtree(aside, ignore_errors=True)
        return None
    os.rename(aside, out)
    return aside


def replace_dir(tmp: Path, out: Path) -> None:
    """Move the finished directory ``tmp`` to ``out``, replacing whatever is there.

    Guarantee: a kill (or power cut, or error) at any moment leaves either the old or the
    new directory under ``out``, never neither and never a mixture.

    * Where the file system offers it (Linux ≥ 3.15: ext4, xfs, btrfs, tmpfs, ...) the two
      names are exchanged in one atomic ``renameat2(RENAME_EXCHANGE)``, then the old
      directory, now under ``tmp``'s hidden name, is removed.
    * Elsewhere (a rename cannot replace a non-empty directory) the old directory is
      renamed aside to ``.NAME.old`` only now that the new one is complete, and the new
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


# --------------------------------------------------------------------------------------
# The output policy
# --------------------------------------------------------------------------------------

#: the file that says a directory was written by a scorpio command (it names the command)
MARKER = ".scorpio-output"

#: the commands a marker may name: a marker naming anything else (empty, garbage, another
#: tool's) is not scorpio's, and its directory is never replaced, ``--force`` or not
MARKER_COMMANDS = frozenset({"batch", "check", "compare", "decode", "fmu", "identify",
                             "paper", "plot", "reanalyze", "simulate", "tune"})

#: a marker is one short line; anything longer is not one scorpio wrote
_MARKER_MAX_BYTES = 256


class OutputError(ConfigError):
    """An output the command may not write to (exit 2): nothing was changed."""


def _on_regular_file(path: Path, use: Callable[[int], Any]) -> Any:
    """``use(fd)`` on the regular file ``path`` opened read-only, never following a
    symbolic link; None when ``path`` is missing, a link, not a regular file or
    unreadable (the one way the markers and the sidecars' files are read)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        return use(fd)
    except OSError:
        return None
    finally:
        os.close(fd)


def _read_small(path: Path, limit: int = _MARKER_MAX_BYTES) -> bytes | None:
    """The first ``limit`` + 1 bytes of the regular file ``path`` (:func:`_on_regular_file`)."""
    return _on_regular_file(path, lambda fd: os.read(fd, limit + 1))


def _parse_marker(data: bytes | None) -> list[str] | None:
    """The lines of a marker (:data:`MARKER` or a file's sidecar) whose first line is
    ``scorpio COMMAND`` with a command of :data:`MARKER_COMMANDS`; None otherwise."""
    if data is None or len(data) > _MARKER_MAX_BYTES:
        return None
    try:
        lines = data.decode("ascii").splitlines()
    except UnicodeDecodeError:
        return None
    if not lines:
        return None
    words = lines[0].split()
    if len(words) != 2 or words[0] != "scorpio" or words[1] not in MARKER_COMMANDS:
        return None
    return [words[1], *(ln.strip() for ln in lines[1:])]


def marked_by(directory: Path) -> str | None:
    """The command named by ``directory``'s marker file, or None: no marker, or one that
    scorpio did not write (empty, garbage, a command that does not exist, a link).

    :func:`has_marker` tells the two None apart."""
    fields = _parse_marker(_read_small(Path(directory) / MARKER))
    return None if fields is None or len(fields) != 1 else fields[0]


def has_marker(directory: Path) -> bool:
    """True if anything (valid or not) is under ``directory``'s marker name."""
    return os.path.lexists(Path(directory) / MARKER)


def mark_output(directory: Path, command: str) -> None:
    """Write ``directory``'s marker file naming ``command`` (one of
    :data:`MARKER_COMMANDS`: a new command must be added there, or its marker would be
    taken for a foreign one)."""
    if command not in MARKER_COMMANDS:
        raise ValueError(f"{command!r} is not in MARKER_COMMANDS")
    write_text_atomic(Path(directory) / MARKER, f"scorpio {command}\n")


def _foreign_marker(out: Path) -> OutputError:
    return OutputError(f"{out}: its {MARKER} was not written by scorpio (it must hold one "
                       "line `scorpio COMMAND`); choose another --out (nothing was changed)")


def _is_within(path: Path, root: Path) -> bool:
    try:
        path.relative_to(root)
    except ValueError:
        return False
    return True


def claim_output(out: Path, command: str, *, force: bool = False,
                 inputs: Sequence[Path | str] = (), create: bool = True,
                 replace: bool = False) -> Path:
    """Claim ``out`` as the output directory of ``scorpio COMMAND``; return it.

    The policy (``docs/cli.md``, "Output directories"):

    * a missing ``out`` is created (with its parents) and marked;
    * an empty directory is marked and used;
    * a directory whose marker names ``command`` was written by this command before and
      is reused (its files are replaced by the new ones); ``force`` replaces a directory
      that a scorpio command wrote, this one or *another* (its contents are removed);
    * anything else — a non-empty directory without the marker, a directory whose marker
      scorpio did not write (empty, garbage, a command that does not exist: see
      :func:`marked_by`), a file, a symbolic link — is refused with one line (exit 2),
      ``force`` or not: a command never renames or deletes what it did not create;
    * an input (a log, a run directory, a spec) inside ``out`` is refused: writing the
      output would replace it.

    With ``replace`` (a command that writes its whole output each time, such as
    ``compare``: not ``batch``, whose finished runs ``--resume`` reuses) its own earlier
    output is emptied too before it is reused, so no file of it is left beside the new
    ones.

    With ``create=False`` nothing is created nor removed (the command writes ``out``
    whole, through :func:`atomic_dir`, which marks it and replaces the old directory in
    one step).
    """
    out = Path(out)
    command = str(command)
    if os.path.islink(out):
        raise OutputError(f"{out}: is a symbolic link; give a directory path for --out "
                          "(nothing was changed)")
    if os.path.lexists(out) and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a directory; give a directory path "
                          "for --out (nothing was changed)")
    try:
        target = out.resolve()
    except (OSError, RuntimeError) as exc:
        raise OutputError(f"{out}: cannot resolve the path ({exc})") from None
    for item in inputs:
        try:
            src = Path(item).resolve()
        except (OSError, RuntimeError):
            continue
        if _is_within(src, target):
            raise OutputError(f"{item}: an input inside the output {out}; writing the "
                              "output would replace it, choose another --out")
    if out.is_dir():
        try:
            entries = [p.name for p in out.iterdir()]
        except OSError as exc:
            raise OutputError(f"{out}: cannot list the directory ({exc.strerror})") from None
        owner = _owner_or_refuse(out, entries)
        if owner is not None and owner != command and not force:
            raise OutputError(f"{out}: holds the output of `scorpio {owner}`, not of "
                              f"`scorpio {command}`; choose another --out, or --force "
                              "to replace it")
        if owner is not None and (force or (replace and owner == command)) and create:
            # --force replaces the directory whole (its own earlier output too): nothing
            # of the previous output is left beside the new one. Without create, the
            # command writes out whole through atomic_dir, which replaces it atomically:
            # nothing is removed before the new output is complete.
            for name in entries:
                if name == MARKER:
                    continue
                p = out / name
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
        if owner != command and create:
            _mark_or_fail(out, command)
        return out
    if not create:
        return out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{out}: a parent folder is a file") from None
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the output directory "
                          f"({exc.strerror})") from None
    _mark_or_fail(out, command)
    return out


def _owner_or_refuse(out: Path, entries: Sequence[str]) -> str | None:
    """The command that wrote the directory ``out`` (listing ``entries``), or None for an
    empty directory; an :class:`OutputError` for a non-empty directory without a marker
    or with one that scorpio did not write."""
    owner = marked_by(out)
    if owner is None and MARKER in entries:
        raise _foreign_marker(out)
    if owner is None and entries:
        raise OutputError(f"{out}: not empty and not written by a scorpio command (no "
                          f"{MARKER}); choose another --out (nothing was changed)")
    return owner


def _mark_or_fail(out: Path, command: str) -> None:
    try:
        mark_output(out, command)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write ({exc.strerror})") from None


# --------------------------------------------------------------------------------------
# The output policy for one file (plot --out, simulate --output-file, check --junit, ...)
# --------------------------------------------------------------------------------------
#
# A single file cannot hold a marker, so its provenance is a sidecar beside it: the file
# NAME written by ``scorpio COMMAND`` has ``.NAME.scorpio-output`` in the same folder,
# holding ``scorpio COMMAND`` and ``sha256 HEX`` (the hash of the bytes written). A file
# is scorpio's only while its bytes still have that hash: one the user edited, or one
# that merely sits beside a copied sidecar, is the user's again. Chosen over one record
# per folder because two commands writing into the same folder at once would then race
# on the record (a lost update makes a scorpio file look like a user's: refused, never
# replaced, but a nuisance), while a sidecar is written by one command only.

#: the files whose presence (all of them) makes a folder a run directory even without a
#: marker (one written before the marker existed, or copied without its hidden file).
#: ``run.json`` alone is not enough: the folders above every output are scanned, and a
#: user's home or project holding a ``run.json`` of its own would refuse every path.
RUN_FILES = ("run.json", "timeseries.parquet")


def sidecar(path: Path) -> Path:
    """Where the provenance of the file ``path`` is recorded: ``.NAME.scorpio-output``
    beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}{MARKER}")


def _sha256(path: Path) -> str | None:
    """The SHA-256 of the regular file ``path`` (hex), never following a link; None if
    it is not one or cannot be read."""
    def digest(fd: int) -> str:
        h = hashlib.sha256()  # hashlib.file_digest is Python >= 3.11; 3.10 is supported
        while block := os.read(fd, 1 << 20):
            h.update(block)
        return h.hexdigest()

    return _on_regular_file(path, digest)


def file_written_by(path: Path) -> str | None:
    """The command that wrote the file ``path``: its sidecar (:func:`sidecar`) names it
    and holds the hash of ``path``'s present bytes; None otherwise (no sidecar, a sidecar
    scorpio did not write, or bytes changed since)."""
    fields = _parse_marker(_read_small(sidecar(path)))
    if fields is None or len(fields) != 2:
        return None
    words = fields[1].split()
    if len(words) != 2 or words[0] != "sha256":
        return None
    return fields[0] if _sha256(path) == words[1] else None


def _scorpio_dir_above(folder: Path) -> Path | None:
    """The nearest of ``folder`` and its parents that is a scorpio output directory (a
    marker, valid or not, or a run's files :data:`RUN_FILES`), or None."""
    for d in (folder, *folder.parents):
        if has_marker(d) or all(os.path.lexists(d / f) for f in RUN_FILES):
            return d
    return None


def claim_file(path: Path, command: str, *, force: bool | None = None,
               inputs: Sequence[Path | str | None] = (),
               outputs: Sequence[Path | str] = ()) -> Path:
    """Claim ``path`` as a file that ``scorpio COMMAND`` writes (``plot --out``,
    ``simulate --output-file``, ``check --junit``, ...); return it.

    The policy for one file (``docs/cli.md``, "Output files"): a missing file may be
    written; an existing one only if a scorpio command wrote it and its bytes are still
    the ones written (:func:`file_written_by`) — this command, or another one with
    ``force``. Refused with one line (an :class:`OutputError`, exit 2), ``force`` or
    not, and nothing changed:

    * an existing file scorpio did not write (or that changed since), a read-only file,
      a directory or anything else that is not a regular file;
    * a symbolic link, to anything or dangling (never followed);
    * a path inside a scorpio output directory (a marker, or a run's ``run.json`` and
      ``timeseries.parquet``), in it or below: the file would mix with the directory's
      files or replace one of them;
    * a path inside one of ``outputs`` (directories this command writes, which may not
      exist yet);
    * a path that is one of ``inputs`` (the same file once resolved, or a hard link to
      it) or lies inside an input directory;
    * a name of scorpio's markers (``*.scorpio-output``).

    ``force`` None means the command has no ``--force`` (the message then does not
    offer it). :func:`output_file` writes a claimed file.
    """
    path = Path(path)
    command = str(command)
    name = path.name
    if not name or name in (".", "..") or str(path).endswith(("/", os.sep)):
        raise OutputError(f"{path}: not a file name; give the path of a file")
    if name.endswith(MARKER):
        raise OutputError(f"{path}: a name of scorpio's output markers; choose another name")
    if os.path.islink(path):
        raise OutputError(f"{path}: is a symbolic link; give the path of a new file or one "
                          "scorpio wrote (nothing was changed)")
    try:
        folder = path.parent.resolve()
    except (OSError, RuntimeError) as exc:
        raise OutputError(f"{path}: cannot resolve the path ({exc})") from None
    target = folder / name
    inside_run = _scorpio_dir_above(folder)
    if inside_run is not None:
        raise OutputError(f"{path}: inside {inside_run}, an output directory of scorpio; a "
                          "file there would mix with its files, choose a path outside it")
    for d in outputs:
        d_res = Path(d).resolve()
        if target == d_res or _is_within(target, d_res):
            raise OutputError(f"{path}: inside this command's output directory {d}; "
                              "choose a path outside it")
    exists = os.path.lexists(path)
    for item in inputs:
        if item is None or not os.path.lexists(item):
            continue  # a shipped name (a scenario, a signal map), not a path
        src = Path(item)
        try:
            same = src.resolve() == target or (exists and os.path.samefile(src, path))
        except (OSError, RuntimeError):
            continue
        if same or (src.is_dir() and _is_within(target, src.resolve())):
            raise OutputError(f"{path}: is the input {item} (or inside it); writing it would "
                              "replace it, choose another path")
    if exists:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{path}: exists and is not a regular file; give the path of "
                              "a file (nothing was changed)")
        if not st.st_mode & stat.S_IWUSR:
            raise OutputError(f"{path}: is read-only; nothing was changed")
        owner = file_written_by(path)
        if owner is None:
            raise OutputError(f"{path}: exists and was not written by scorpio (or changed "
                              f"since: no matching {sidecar(path).name}); choose another "
                              "path (nothing was changed)")
        if owner != command and not force:
            hint = "" if force is None else ", or --force to replace it"
            raise OutputError(f"{path}: holds the output of `scorpio {owner}`, not of "
                              f"`scorpio {command}`; choose another path{hint}")
    else:
        rec = sidecar(path)
        if os.path.lexists(rec) and _parse_marker(_read_small(rec)) is None:
            raise OutputError(f"{rec}: exists and was not written by scorpio; choose "
                              "another path (nothing was changed)")
    return path


def _new_temp(path: Path) -> Path:
    """Create a new empty file beside ``path`` under a hidden random name that keeps its
    suffix (matplotlib and python-can pick a format by it): ``.STEM.partial-XXXX.SUFFIX``.

    ``O_CREAT | O_EXCL`` with ``O_NOFOLLOW``: never a file or link that was already
    there. The mode is 0666 less the umask, as any new file."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    for _ in range(100):
        tmp = path.with_name(f".{path.stem}.partial-{secrets.token_hex(4)}{path.suffix}")
        try:
            os.close(os.open(tmp, flags, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path))


@contextlib.contextmanager
def output_file(path: Path, command: str, *, force: bool | None = None,
                inputs: Sequence[Path | str | None] = (),
                outputs: Sequence[Path | str] = ()) -> Iterator[Path]:
    """Write the file ``path`` of ``scorpio COMMAND`` under the policy of
    :func:`claim_file` (same arguments), atomically.

    Yields a new empty temporary file beside ``path`` (:func:`_new_temp`) to write;
    when the block ends without an exception the claim is checked again (nothing may
    have taken the name meanwhile), the temporary file is renamed to ``path`` (a rename
    replaces a name, it never follows a link) and its sidecar records the command and
    the hash of the bytes written. On an exception the temporary file is removed and
    ``path`` is left as it was; an ``OSError`` becomes a one-line :class:`OutputError`.
    Missing parent folders are created.
    """
    path = Path(path)
    kw = {"force": force, "inputs": inputs, "outputs": outputs}
    claim_file(path, command, **kw)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _new_temp(path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        yield tmp
        claim_file(path, command, **kw)
        digest = _sha256(tmp)
        if digest is None:
            raise OutputError(f"{path}: the temporary file {tmp.name} was replaced while "
                              "it was written; nothing was changed")
        os.replace(tmp, path)
        _write_new(sidecar(path), f"scorpio {command}\nsha256 {digest}\n".encode("ascii"))
    except OSError as exc:
        _remove_temp(tmp)
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        _remove_temp(tmp)
        raise


def _write_new(path: Path, data: bytes) -> None:
    """Put ``data`` under ``path`` atomically through a new temporary file
    (:func:`_new_temp`, opened again without following a link), renamed over ``path``."""
    tmp = _new_temp(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        _remove_temp(tmp)
        raise


def _remove_temp(tmp: Path) -> None:
    with contextlib.suppress(FileNotFoundError, IsADirectoryError, NotADirectoryError):
        tmp.unlink()


def write_output_file(path: Path, data: bytes | str, command: str, *,
                      force: bool | None = None, inputs: Sequence[Path | str | None] = (),
                      outputs: Sequence[Path | str] = ()) -> Path:
    """Write ``data`` (``str`` as UTF-8) to the file ``path`` of ``scorpio COMMAND``
    through :func:`output_file`; return ``path``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with output_file(path, command, force=force, inputs=inputs, outputs=outputs) as tmp:
        with os.fdopen(os.open(tmp, os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0)), "wb") as f:
            f.write(raw)
    return Path(path)


#: longest file name made from data (bytes): far below the usual 255-byte limit, so a
#: suffix (``.parquet``) and a collision counter (``_2``) still fit
MAX_NAME_BYTES = 120
_UNSAFE = set('/\\:*?"<>|')
_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(10)),
             *(f"LPT{i}" for i in range(10))}


def safe_name(name: object, taken: set[str] | None = None, default: str = "unnamed") -> str:
    """A file name made from ``name`` (a DBC message, a variant, a scenario, a log name).

    Path separators, ``..``, control characters and the characters Windows refuses become
    ``_``; leading dots and spaces are removed (no hidden or relative names); the result
    is at most :data:`MAX_NAME_BYTES` bytes of UTF-8 and never empty, ``.`` or ``..``.
    With ``taken`` (the names already used in one directory, compared case-insensitively
    for case-insensitive file systems), a collision gets ``_2``, ``_3``, ... and the name
    is added to ``taken``.
    """
    text = str(name)
    chars = []
    for ch in text:
        if ch in _UNSAFE or ord(ch) < 32 or ord(ch) == 127 or ch.isspace() and ch != " ":
            chars.append("_")
        else:
            chars.append(ch)
    text = "".join(chars).replace("..", "_").strip(" .")
    while text.encode("utf-8") and len(text.encode("utf-8")) > MAX_NAME_BYTES:
        text = text[:-1]
    text = text.strip(" .") or default
    if text.split(".")[0].upper() in _RESERVED:
        text = f"_{text}"
    if taken is not None:
        base, n = text, 1
        while text.casefold() in {t.casefold() for t in taken}:
            n += 1
            text = f"{base}_{n}"
        taken.add(text)
    return text


def inside(root: Path, *names: str) -> Path:
    """``root / names...``, checked to stay inside ``root`` once resolved (symbolic links
    included); an :class:`OutputError` otherwise. ``names`` should come from
    :func:`safe_name`; this is the second line of defence."""
    root = Path(root)
    path = root.joinpath(*names)
    base = root.resolve()
    if not _is_within(path.resolve(), base) or path.resolve() == base:
        raise OutputError(f"{path}: a name from the data leads outside {root}")
    return path


@contextlib.contextmanager
def atomic_dir(out: Path, kind: str = "partial", command: str | None = None
               ) -> Iterator[Path]:
    """Yield a new empty hidden directory beside ``out`` (``.NAME.KIND-PID``); when the
    block ends without an exception it takes ``out``'s place (:func:`replace_dir`),
    otherwise it is removed and ``out`` is left as it was.

    ``out``'s parent is created. ``OSError`` (permission, disk full) is raised as is,
    after the temporary directory is removed: callers turn it into their one-line error.

    Output policy: with ``command``, the new directory holds the marker naming it, and an
    existing ``out`` is replaced only if a scorpio command wrote it (its marker) or it is
    empty; a foreign directory, a file or a symbolic link under ``out`` is refused
    (:class:`OutputError`) before anything is written.
    """
    out = Path(out)
    if command is not None and os.path.lexists(out):
        if os.path.islink(out) or not out.is_dir():
            raise OutputError(f"{out}: exists and is not a directory (or is a symbolic "
                              "link); nothing was changed")
        _owner_or_refuse(out, [p.name for p in out.iterdir()])
    tmp = out.parent / f".{out.name}.{kind}-{os.getpid()}"
    out.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(out)  # a directory left aside by a kill during a previous replacement
    if os.path.lexists(tmp):
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        if command is not None:
            mark_output(tmp, command)
        yield tmp
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# --------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------


#: the matplotlib style of an event marker (a vertical line at a push, a payload, a
#: release, a drive command) on every figure: compare, paper, the reanalysis report
EVENT_STYLE = {"color": "0.45", "linestyle": "--", "linewidth": 0.9, "zorder": 0}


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


def inline_html(text: Any) -> str:
    """One line of text as HTML: escaped, with Markdown's inline `` `code` `` and
    ``**bold**`` (the captions and notes of the reports, written once for both pages)."""
    s = html.escape(str(text))
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)


def embedded_png(path: Path, alt: str, caption: str | None = None) -> str:
    """A ``<figure>`` holding the PNG file ``path`` as a base64 ``data:`` URI (a report
    page that is one self-contained file), with ``alt`` text and an optional caption
    (plain text, escaped)."""
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    cap = "" if caption is None else f"<figcaption>{html.escape(caption)}</figcaption>"
    return (f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'
            f"{cap}</figure>")


__all__ = ["MARKER", "MARKER_COMMANDS", "OutputError", "atomic_dir", "atomic_path", "claim_file",
           "claim_output", "embedded_png", "file_written_by", "has_marker", "html_table",
           "inline_html", "inside", "mark_output", "markdown_table", "marked_by", "output_file",
           "recover_dir", "replace_dir", "safe_name", "sidecar", "temporary_name", "to_jsonable",
           "write_bytes_atomic", "write_json_atomic", "write_output_file", "write_text_atomic"]

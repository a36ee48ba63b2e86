"""Write a file under a temporary name and rename it when complete."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    The temporary name keeps ``path``'s suffix (python-can picks writers by suffix).
    On an exception the temporary file is removed and nothing exists under ``path``
    (a previous file of that name is left as it was).

    Parameters
    ----------
    path : Path
        The final file name.

    Yields
    ------
    Path
        Where to write.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise

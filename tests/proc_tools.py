"""Finding a running batch's worker processes (for the tests that kill them)."""

import subprocess


def _children(pid: int) -> list[tuple[int, str]]:
    out = subprocess.run(["ps", "-ww", "-o", "pid=,args=", "--ppid", str(pid)],
                         capture_output=True, text=True).stdout
    return [(int(line.split(None, 1)[0]), line.split(None, 1)[1] if " " in line.strip()
             else "") for line in out.splitlines() if line.strip()]


def batch_workers(pid: int) -> list[int]:
    """Worker processes of the local executor of the batch process ``pid``.

    The executor's workers are forked by a multiprocessing forkserver, itself a child of
    the batch process; they are the forkserver's children.
    """
    workers = []
    for child, args in _children(pid):
        if "forkserver" in args:
            workers += [w for w, _ in _children(child)]
    return workers


def dask_workers(pid: int) -> list[int]:
    """Worker processes of a Dask ``LocalCluster`` that the batch process ``pid`` started.

    They are the batch process's own children (forked, or spawned when restarted),
    besides any multiprocessing helper (forkserver, resource tracker).
    """
    return [child for child, args in _children(pid)
            if "forkserver" not in args and "resource_tracker" not in args]

"""Attack classes of issue 21 ("trust"), property-based, for ``docs/reliability.md``.

Each class draws many cases of one kind of hostile input and asserts, for every case, the
same invariants as the issue-14 classes: the case ends in time with success or at most a
one-line project error (the documented exit), nothing the command did not create is
changed, renamed or deleted, and nothing damaged is reported as complete. A case that does
otherwise fails its test before it is counted.

- **file outputs**: every single-file option (``plot --out``, ``simulate --output-file``,
  ``check --junit`` / ``--markdown``, ``fmu build --out``) against every state of its target
  (missing, a user's file, a read-only file, a symbolic link to a user's file, a dangling
  link, a path inside a run directory, one of the command's inputs, the command's own earlier
  file, another command's, one of scorpio's edited since), with and without ``--force``,
  through the one policy every option calls (:func:`scorpio.pipeline.output.output_file`).
- **ROS 2 damage**, **CSV non-finite values**, **identify / tune inputs**: below.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest_plugins = ["fuzz_report"]


def record(*args: object) -> None:
    import fuzz_report  # loaded as a plugin (pytest_plugins) before any test runs

    fuzz_report.record(*args)


SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

# ------------------------------------------------------------------ file outputs

#: command -> (the file option, whether it has --force)
FILE_OPTIONS = {"plot": ("--out FILE.png", False), "simulate": ("--output-file", True),
                "check": ("--junit / --markdown", False), "fmu": ("build --out", False)}
FILE_STATES = ("missing", "a user's file", "a read-only file", "a symlink to a user's file",
               "a dangling symlink", "inside a run directory", "one of its inputs",
               "its own earlier file", "another command's file",
               "scorpio's file, edited since")
#: the states a command may write over (with --force: another command's file too)
WRITABLE = {"missing", "its own earlier file"}


def _snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root`` (links not followed): kind, bytes, mode, mtime."""
    snap = {}
    for p in sorted(root.rglob("*")):
        st_ = p.lstat()
        if stat.S_ISLNK(st_.st_mode):
            snap[str(p.relative_to(root))] = ("link", os.readlink(p))
        elif stat.S_ISREG(st_.st_mode):
            snap[str(p.relative_to(root))] = ("file", p.read_bytes(), st_.st_mode,
                                              st_.st_mtime_ns)
        else:
            snap[str(p.relative_to(root))] = ("dir",)
    return snap


def test_file_outputs_never_touch_what_scorpio_did_not_write(tmp_path: Path) -> None:
    from scorpio.errors import ConfigError
    from scorpio.pipeline.output import MARKER, file_written_by, sidecar, write_output_file

    k = [0]

    @SETTINGS
    @given(state=st.sampled_from(FILE_STATES), force=st.booleans(),
           command=st.sampled_from(sorted(FILE_OPTIONS)))
    def case(state: str, force: bool, command: str) -> None:
        k[0] += 1
        root = tmp_path / str(k[0])
        root.mkdir()
        user = root / "thesis.pdf"
        user.write_bytes(b"the user's thesis")
        inp = root / "input.toml"
        inp.write_text('description = "in"\n')
        target = root / "out.bin"
        other = "plot" if command != "plot" else "check"
        has_force = FILE_OPTIONS[command][1]
        if state == "a user's file":
            target.write_bytes(b"user data")
        elif state == "a read-only file":
            target.write_bytes(b"user data")
            target.chmod(0o444)
        elif state == "a symlink to a user's file":
            target.symlink_to(user)
        elif state == "a dangling symlink":
            target.symlink_to(root / "nowhere")
        elif state == "inside a run directory":
            run = root / "run"
            run.mkdir()
            (run / MARKER).write_text("scorpio simulate\n")
            (run / "run.json").write_text("{}")
            target = run / "out.bin"
        elif state == "one of its inputs":
            target = inp
        elif state == "its own earlier file":
            write_output_file(target, b"first", command)
        elif state == "another command's file":
            write_output_file(target, b"first", other)
        elif state == "scorpio's file, edited since":
            write_output_file(target, b"first", command)
            target.write_bytes(b"edited by the user")
        before = _snapshot(root)
        try:
            write_output_file(target, b"new content", command,
                              force=force if has_force else None, inputs=[inp])
            outcome = "written"
        except ConfigError as exc:
            assert "\n" not in str(exc) and str(target.name) in str(exc), str(exc)
            outcome = "refused, one line"
        after = _snapshot(root)
        may_write = state in WRITABLE or (state == "another command's file" and force
                                          and has_force)
        if may_write:
            assert outcome == "written", (state, force, command)
            assert target.read_bytes() == b"new content"
            assert file_written_by(target) == command
            changed = {p for p in set(before) | set(after) if before.get(p) != after.get(p)}
            ours = {str(target.relative_to(root)), str(sidecar(target).relative_to(root))}
            assert changed <= ours, (state, changed)
        else:
            assert outcome == "refused, one line", (state, force, command)
            assert after == before, (state, force, command)
        assert user.read_bytes() == b"the user's thesis"
        record("untrusted", f"file output: {state}" + (", --force" if force and has_force
                                                      else ""), outcome, None)

    case()

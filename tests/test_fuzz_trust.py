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

import numpy as np
import pytest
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


# ------------------------------------------------------------------ ROS 2 damage

ROS2_DAMAGE = ("none", "cdr cut", "cdr overwritten", "stamps jump back", "absurd stamp",
               "storage cut", "metadata count")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("damage", ROS2_DAMAGE)
def test_ros2_damage_is_never_complete(tmp_path: Path, storage: str, damage: str) -> None:
    """rosbag2 bags (MCAP and SQLite storage) damaged one way each: CDR payloads of every
    k-th IMU message cut or overwritten, header stamps jumping back by 1.5-10 s from a
    message on, one stamp years away (at most 12: a ROS 2 ``Time.sec`` is int32, 2038),
    the storage file cut, ``metadata.yaml`` declaring more messages. The undamaged bag
    reads complete; every damaged one partial, every IMU row it returns the one written."""
    import yaml
    from test_bag_damage import assert_intact, imu_rows
    from test_ros2 import N, write_bag

    k = [0]

    # every storage x damage (parametrized: each is covered), the damage's size drawn
    @settings(SETTINGS, max_examples=1 if damage == "none" else 2)
    @given(every=st.integers(3, 40), at=st.integers(0, N - 1),
           back_s=st.floats(1.5, 10.0), years=st.integers(2, 12),
           fraction=st.floats(0.2, 0.95), extra=st.integers(1, 50))
    def case(every: int, at: int, back_s: float, years: int, fraction: float,
             extra: int) -> None:
        k[0] += 1
        stamp = payload = None
        if damage == "cdr cut":
            def payload(i: int, cdr: bytes) -> bytes:
                return cdr[: len(cdr) // 3] if i % every == 0 else cdr
        elif damage == "cdr overwritten":
            def payload(i: int, cdr: bytes) -> bytes:
                return cdr[:4] + b"\xff" * (len(cdr) - 4) if i % every == 0 else cdr
        elif damage == "stamps jump back":
            at = max(at, 1)

            def stamp(i: int, t: int) -> int:
                return t - int(back_s * 1e9) if i >= at else t
        elif damage == "absurd stamp":
            def stamp(i: int, t: int) -> int:
                return t + years * 365 * 86400 * 10**9 if i == at else t
        bag = write_bag(tmp_path / f"b{k[0]}", storage, stamp=stamp, payload=payload)
        if damage == "storage cut":
            (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
            raw = f.read_bytes()
            f.write_bytes(raw[: int(len(raw) * fraction)])
        elif damage == "metadata count":
            meta = bag / "metadata.yaml"
            doc = yaml.safe_load(meta.read_text())
            info = doc["rosbag2_bagfile_information"]
            for topic in info["topics_with_message_count"]:
                if topic["topic_metadata"]["name"] == "/imu/data":
                    topic["message_count"] += extra
            meta.write_text(yaml.safe_dump(doc))
        from scorpio.errors import ScorpioError

        try:
            t, gy, rep = imu_rows(bag)
        except ScorpioError as exc:
            assert damage == "storage cut" and "\n" not in str(exc), (damage, exc)
            outcome = "refused, one line"
        else:
            assert len(t) <= N
            assert_intact(t, gy)
            if damage == "none":
                assert not rep["partial"] and len(t) == N, rep
                outcome = "complete"
            else:
                assert rep["partial"], (storage, damage, rep)
                outcome = "partial"
        record("readers", f"ros2 ({storage}): {damage}", outcome, None)

    case()


# ------------------------------------------------------------------ CSV non-finite values

DATA = Path(__file__).parent / "data"
BAD_CELLS = ("", "nan", "NaN", "inf", "-inf", "Infinity")


@pytest.fixture(scope="module")
def phone_rows() -> list[str]:
    """The header and the first 2 s of the real phone IMU export."""
    lines = (DATA / "phone_imu.csv").read_text().splitlines()
    return lines[:401]


def test_csv_non_finite_values_are_counted_and_dropped(tmp_path: Path,
                                                       phone_rows: list[str]) -> None:
    """Cells of the real phone IMU CSV replaced by an empty cell, ``nan`` or ``inf`` —
    in the time column or in a mapped channel, one to twenty of them: the read is
    partial, every damaged row or sample is counted, and every sample the channels hand
    to the estimators is finite; the untouched CSV reads complete."""
    from scorpio.config import load_toml
    from scorpio.pipeline.logs.signal_map import load_channels

    k = [0]
    header = phone_rows[0].split(",")
    n_rows, n_cols = len(phone_rows) - 1, len(header)
    spec = load_toml(DATA / "phone_imu.toml")
    names = [spec["map"]["time_column"]] + [c["column"] for c in spec["channels"].values()]
    mapped = {j for j, h in enumerate(header) if any(h.startswith(n) for n in names)}

    @settings(SETTINGS, max_examples=60)
    @given(cells=st.lists(st.tuples(st.integers(0, n_rows - 1), st.integers(0, n_cols - 1),
                                    st.sampled_from(BAD_CELLS)), min_size=0, max_size=20))
    def case(cells: list[tuple[int, int, str]]) -> None:
        k[0] += 1
        rows = [r.split(",") for r in phone_rows[1:]]
        for i, j, v in cells:
            rows[i][j] = v
        path = tmp_path / f"c{k[0]}.csv"
        path.write_text("\n".join([phone_rows[0]] + [",".join(r) for r in rows]) + "\n")
        data = load_channels(path, DATA / "phone_imu.toml")
        rep = data.read_report
        for name, (t, v) in data.channels.items():
            assert np.isfinite(v).all() and len(t) == len(v), name
        if any(j in mapped for _, j, _ in cells):
            assert rep.partial, cells
            outcome = "partial, non-finite dropped"
        else:  # untouched, or only a column the map does not read: nothing lost
            assert not rep.partial, cells
            assert all(len(v) == n_rows for _, v in data.channels.values())
            outcome = "complete" if not cells else "complete (unmapped column)"
        record("readers", "csv non-finite: phone IMU export", outcome, None)

    case()


# ------------------------------------------------------------------ identify / tune inputs

#: a value as a user may type it: numbers of every size and sign, non-finite, text
TYPED = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                  st.sampled_from(["0", "-0", "1e400", "-1e400", "1e308", "nan", "inf", "",
                                   "abc", "1,5", "0x10", "175", "0.19"]),
                  st.integers(-10**20, 10**20).map(str))


def test_identify_known_values_are_valid_or_one_line(tmp_path: Path) -> None:
    """``--known NAME=VALUE`` lists (names fitted, known, unknown; values of every size,
    sign and kind; names repeated) with ``--free`` lists: accepted only when every value
    is finite and inside its physical range, else one ConfigError line naming it."""
    import math

    from scorpio.errors import ConfigError
    from scorpio.pipeline.identify.report import FITTABLE, choose_free, parse_known
    from scorpio.pipeline.sim.scenario import _validate_plant

    names = st.sampled_from([*FITTABLE, "Q", "plant.M", "m", " M"])

    @settings(SETTINGS, max_examples=150)
    @given(known=st.lists(st.tuples(names, TYPED), max_size=4),
           free=st.lists(st.sampled_from(list(FITTABLE)), max_size=2))
    def case(known: list[tuple[str, str]], free: list[str]) -> None:
        items = [f"{n}={v}" for n, v in known]
        try:
            parsed = parse_known(items)
            chosen = choose_free(free, parsed)
        except ConfigError as exc:
            assert "\n" not in str(exc)
            record("loaders", "identify --known / --free", "ConfigError, one line", None)
            return
        for n, v in parsed.items():  # what was accepted is a finite, physical value
            assert math.isfinite(v)
            _validate_plant({n: v}, "check")
        assert not set(chosen) & set(parsed)
        record("loaders", "identify --known / --free", "valid", None)

    case()


def test_tune_budget_seed_scheduler_are_valid_or_one_line() -> None:
    """``scorpio tune``'s ``--budget`` (with and without ``--yes``), ``--seed`` and
    ``--scheduler`` drawn from every size and form: accepted only inside the documented
    ranges, else one ConfigError line; nothing is contacted for a malformed address."""
    from scorpio.errors import ConfigError
    from scorpio.pipeline.batch.engine import check_scheduler
    from scorpio.pipeline.tuning.study import BUDGET_CEILING, BUDGET_MAX, check_budget, check_seed

    @settings(SETTINGS, max_examples=150)
    @given(budget=st.integers(-10, 2**70), yes=st.booleans(), seed=st.integers(-2**40, 2**70),
           address=st.one_of(st.text(max_size=30),
                             st.sampled_from(["tcp://", "host:notaport", "tcp://h:0",
                                              "tcp://h:65536", "inproc://x", "garbage",
                                              "tcp://127.0.0.1:8786", "127.0.0.1:1"])))
    def case(budget: int, yes: bool, seed: int, address: str) -> None:
        for what, call in (("budget", lambda: check_budget(budget, yes=yes)),
                           ("seed", lambda: check_seed(seed)),
                           ("scheduler", lambda: check_scheduler(address))):
            try:
                call()
                outcome = "valid"
            except ConfigError as exc:
                assert "\n" not in str(exc)
                outcome = "ConfigError, one line"
            if what == "seed":
                assert (outcome == "valid") == (0 <= seed < 2**32), seed
            if what == "budget" and outcome == "valid":
                assert 1 <= budget <= BUDGET_MAX and (yes or budget <= BUDGET_CEILING), budget
            record("loaders", f"tune --{what}", outcome, None)

    case()

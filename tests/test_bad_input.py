"""One line, never a traceback; one batch per directory; byte-identical logs (issue 14,
items 3 to 6). Each case here was a traceback, a wrong exit status, a run counted
complete with a cut log, or two batches in one directory before its fix."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from real_data import REAL

from scorpio.config import load_toml
from scorpio.errors import ConfigError
from scorpio.pipeline.batch import spec as batch_spec
from scorpio.pipeline.batch.engine import LOCK_NAME, batch_lock, run_batch
from scorpio.pipeline.output import claim_output
from scorpio.pipeline.sim.runner import simulate

SHORT = 'description = "short"\nduration = 0.1\n'
SPEC = ('description = "t"\nscenarios = ["{scen}"]\ncontrollers = ["pid"]\n'
        'seeds = [0, 1]\nlogs = "all"\n')


def _cli(*args: str, env: dict | None = None, cwd: Path | None = None
         ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scorpio.pipeline", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def _one_line(p: subprocess.CompletedProcess, code: int, *words: str) -> None:
    assert p.returncode == code, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1, p.stderr
    for w in words:
        assert w in errors[0], errors[0]


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("scen") / "short.toml"
    p.write_text(SHORT)
    return p


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory: pytest.TempPathFactory, short: Path) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("batch")
    spec = d / "b.toml"
    spec.write_text(SPEC.format(scen=short))
    run_batch(batch_spec.load(spec), d / "b", workers=1)
    return spec, d / "b"


# --------------------------------------------------------------- values at load time


def test_negative_seed_is_one_line(tmp_path: Path) -> None:
    _one_line(_cli("simulate", "stand", "--seed", "-1", "--out", str(tmp_path / "r")), 2,
              "--seed")
    with pytest.raises(ConfigError, match="seed"):
        simulate("stand", "pid", seed=2**64, overrides={"duration": 0.1}, compute=False)


def test_event_time_beyond_any_run_is_a_config_error(tmp_path: Path) -> None:
    scen = tmp_path / "pay.toml"
    scen.write_text(SHORT + "[[payload]]\nt = 1e300\nmass = 5.0\n")
    _one_line(_cli("simulate", str(scen), "--out", str(tmp_path / "r")), 2,
              "payload[0].t")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("text", ["a = " + "[" * 3000 + "]" * 3000,
                                  "a = " + "{b = " * 3000 + "1" + "}" * 3000])
def test_deeply_nested_toml_is_refused(tmp_path: Path, text: str) -> None:
    p = tmp_path / "deep.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match="nested deeper"):
        load_toml(p)
    _one_line(_cli("simulate", str(p), "--out", str(tmp_path / "r")), 2, "nested deeper")


def test_nesting_inside_strings_and_comments_is_not_counted(tmp_path: Path) -> None:
    p = tmp_path / "ok.toml"
    p.write_text('s = "' + "[" * 100 + '"\n# ' + "{" * 100 + "\nm = '''\n" + "[" * 100
                 + "\n'''\nx = [[1, 2], [3]]\n")
    assert load_toml(p)["x"] == [[1, 2], [3]]


def test_huge_toml_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "big.toml"
    with open(p, "wb") as fh:
        fh.truncate(17 * 2**20)
    with pytest.raises(ConfigError, match="larger than"):
        load_toml(p)


@pytest.mark.parametrize("key", ["plant.M", "plant.r"])
def test_unphysical_plant_value_is_exit_2_naming_the_key(tmp_path: Path, key: str) -> None:
    _one_line(_cli("simulate", "stand", "--set", f"{key}=0", "--set", "duration=0.1",
                   "--out", str(tmp_path / "r")), 2, f"'{key}'", "not physical")


# --------------------------------------------------------------- files and state


@pytest.mark.parametrize("content", [None, "[]", '{"runs": 3}', "\x00\xff"])
def test_damaged_batch_json_with_resume_is_one_line(tmp_path: Path, batch_dir: tuple,
                                                    content: str | None) -> None:
    spec, src = batch_dir
    out = tmp_path / "b"
    subprocess.run(["cp", "-a", str(src), str(out)], check=True)
    info = out / "batch.json"
    info.write_text(info.read_text()[:100] if content is None else content)
    _one_line(_cli("batch", str(spec), "--out", str(out), "--resume"), 2, "batch.json")
    _one_line(_cli("batch", "status", str(out)), 2, "batch.json")


def test_batch_out_a_file_is_one_line(tmp_path: Path, batch_dir: tuple) -> None:
    spec, _ = batch_dir
    (tmp_path / "f").write_text("data")
    _one_line(_cli("batch", str(spec), "--out", str(tmp_path / "f")), 2, "not a directory")
    assert (tmp_path / "f").read_text() == "data"


def test_unwritable_cache_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    _one_line(_cli("simulate", "stand", "--set", "duration=0.1", "--out",
                   str(tmp_path / "r"), env={"SCORPIO_CACHE": str(tmp_path / "file")}),
              2, "SCORPIO_CACHE")


def test_empty_and_sparse_csv_in_reanalyze_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "empty.csv").write_bytes(b"")
    _one_line(_cli("reanalyze", str(tmp_path / "empty.csv"), "--out", str(tmp_path / "a")),
              2, "empty")
    sparse = tmp_path / "sparse.csv"
    with open(sparse, "wb") as fh:
        fh.write(b"t,acc_x,acc_z,gyro_y\n0,0,0,0\n")
        fh.truncate(2 * 2**30)  # 2 GB, almost all a hole of zero bytes
    t0 = time.monotonic()
    _one_line(_cli("reanalyze", str(sparse), "--out", str(tmp_path / "b")), 2, "sparse.csv")
    assert time.monotonic() - t0 < 60


def test_run_json_holding_a_list_is_one_line(tmp_path: Path, short: Path) -> None:
    run = tmp_path / "r"
    assert _cli("simulate", str(short), "-c", "pid", "--out", str(run)).returncode == 0
    (run / "run.json").write_text("[]")
    _one_line(_cli("reanalyze", str(run), "--out", str(tmp_path / "o")), 2, "run.json")
    _one_line(_cli("compare", str(run), "--out", str(tmp_path / "c")), 2, "run.json")


@pytest.mark.parametrize("name,cut", [("log.mcap", 5000), ("can.blf", 300)])
def test_reanalyze_damaged_log_is_exit_3_with_the_readers_reason(
        tmp_path: Path, short: Path, name: str, cut: int) -> None:
    run = tmp_path / "r"
    assert _cli("simulate", str(short), "--out", str(run)).returncode == 0
    log = tmp_path / f"cut{Path(name).suffix}"
    log.write_bytes((run / name).read_bytes()[:cut])
    p = _cli("reanalyze", str(log), "--out", str(tmp_path / "o"))
    _one_line(p, 3, "damaged log", "frames up to byte")
    d = _cli("decode", str(log), "--dbc", str(REAL / "gnss.dbc"), "--out",
             str(tmp_path / "d")) if name == "can.blf" else None
    if d is not None:  # the same reason as decode's
        assert d.returncode == 3
        assert p.stderr.split("up to ")[1].split(";")[0] in d.stderr


# --------------------------------------------------------------- batches


def test_resume_reruns_runs_whose_logs_were_cut(tmp_path: Path, batch_dir: tuple) -> None:
    spec, src = batch_dir
    out = tmp_path / "b"
    subprocess.run(["cp", "-a", str(src), str(out)], check=True)
    a, b = sorted((out / "runs").iterdir())
    for victim in (a / "log.mcap", b / "can.blf"):
        victim.write_bytes(victim.read_bytes()[:40])
    df = run_batch(batch_spec.load(spec), out, workers=1, resume=True)
    assert (df["worker"] != "resumed").sum() == 2 and (df["status"] == "complete").all()


def test_one_batch_per_directory(tmp_path: Path, batch_dir: tuple) -> None:
    spec, _ = batch_dir
    out = tmp_path / "b"
    claim_output(out, "batch")  # what run_batch does before it takes the lock
    with batch_lock(out):
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
        _one_line(_cli("batch", str(spec), "--out", str(out)), 2, "another batch",
                  str(os.getpid()))
        _one_line(_cli("batch", str(spec), "--out", str(out), "--resume"), 2,
                  "another batch")
    assert not (out / LOCK_NAME).exists()


def test_a_stale_lock_is_taken_over(tmp_path: Path, batch_dir: tuple) -> None:
    spec, _ = batch_dir
    out = tmp_path / "b"
    claim_output(out, "batch")
    (out / LOCK_NAME).write_text("999999999\n")  # its owner is gone: no flock held
    p = _cli("batch", str(spec), "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert "stale lock" in p.stderr and not (out / LOCK_NAME).exists()


def _children(pid: int) -> set[int]:
    out = set()
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_workers_end_with_their_parent(tmp_path: Path) -> None:
    long = tmp_path / "long.toml"
    long.write_text('description = "long"\nduration = 120.0\n')
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.format(scen=long).replace('"all"', '"none"'))
    p = subprocess.Popen([sys.executable, "-m", "scorpio.pipeline", "batch", str(spec),
                          "--out", str(tmp_path / "b"), "--workers", "2"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while time.monotonic() < deadline and len(workers) < 2:
            workers = {w for fs in _children(p.pid) for w in _children(fs)}
            time.sleep(0.1)
        assert len(workers) == 2, "the workers did not start"
        time.sleep(1.0)  # the workers are in their (two-minute) runs
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)], "workers outlived their batch by > 5 s"


# --------------------------------------------------------------- identical logs


def test_identical_runs_give_byte_identical_logs(tmp_path: Path, short: Path) -> None:
    for d in ("a", "b"):
        assert _cli("simulate", str(short), "--out", str(tmp_path / d)).returncode == 0
    for name in ("log.mcap", "can.blf", "timeseries.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    meta = json.loads((tmp_path / "a" / "run.json").read_text())
    assert "sim_wall_time_s" in meta  # wall times stay in run.json

"""Run directories written by `simulate` on real runs: complete, readable, consistent."""

import json
import signal
import subprocess
import sys
import time

import can
import cantools
import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from proc_tools import wait_until_the_plant_is_loaded

from scorpio.data import SCORPIO_DBC
from scorpio.pipeline.sim.runner import simulate

DBC = cantools.database.load_file(SCORPIO_DBC)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "push"
    r = simulate("push_150N", "anc", seed=2, overrides={"duration": 3.0}, out=out)
    return r, out


def test_run_directory_is_complete(run):
    r, out = run
    assert {p.name for p in out.iterdir()} == {".scorpio-output", "run.json",
                                               "timeseries.parquet",
                                               "metrics.json", "log.mcap", "can.blf"}
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "complete" and meta["seed"] == 2
    assert meta["controller"]["name"] == "anc" and meta["controller"]["params"]
    assert len(meta["fmu_sha256"]) == 64 and meta["versions"]["fmpy"]
    assert meta["scenario"]["push"][0]["peak"] == 150.0
    assert json.loads((out / "metrics.json").read_text()) == json.loads(
        json.dumps(r.metrics))
    assert not list(out.parent.glob(".*partial*"))


def test_parquet_equals_the_timeseries(run):
    r, out = run
    back = pd.read_parquet(out / "timeseries.parquet")
    pd.testing.assert_frame_equal(back, r.timeseries, check_exact=True)


def test_mcap_reads_back_and_matches_the_parquet(run):
    r, out = run
    ts = r.timeseries
    imu = []
    with open(out / "log.mcap", "rb") as fh:
        reader = make_reader(fh)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        for schema, channel, message in reader.iter_messages(topics=["/imu"]):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            imu.append((message.log_time, json.loads(message.data)))
    assert {"/imu", "/encoders", "/compass", "/actuation", "/controller", "/truth"} <= topics
    assert len(imu) == len(ts)
    t_ns = np.array([t for t, _ in imu])
    np.testing.assert_array_equal(np.diff(t_ns), 5_000_000)
    acc_x = np.array([m["acc_x"] for _, m in imu])
    np.testing.assert_allclose(acc_x, ts["acc_x"], rtol=1e-14, atol=0)


def test_every_can_frame_decodes_and_imu_matches_within_resolution(run):
    r, out = run
    ts = r.timeseries
    acc, n = [], 0
    for msg in can.BLFReader(str(out / "can.blf")):
        decoded = DBC.decode_message(msg.arbitration_id, msg.data)  # raises if unknown
        n += 1
        if msg.arbitration_id == 0x101:
            acc.append(decoded["ImuAccX"])
    assert n > 5 * len(ts)
    scale = DBC.get_message_by_name("IMU_Accel").get_signal_by_name("ImuAccX").scale
    assert len(acc) == len(ts)
    assert np.max(np.abs(np.array(acc) - ts["acc_x"].to_numpy())) <= scale / 2 + 1e-12


def test_ctrl_c_during_simulate_leaves_valid_flagged_logs(tmp_path):
    out = tmp_path / "long"
    p = subprocess.Popen([sys.executable, "-m", "scorpio.pipeline", "simulate", "stand",
                          "--set", "duration=3600", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until_the_plant_is_loaded(p)
    time.sleep(1.0)  # some hundred steps of the loop
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stdout + stderr
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "interrupted"
    ts = pd.read_parquet(out / "timeseries.parquet")
    assert 0 < len(ts) == meta["steps"] < meta["steps_planned"]
    with open(out / "log.mcap", "rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages(topics=["/imu"])) == len(ts)
    assert sum(1 for _ in can.BLFReader(str(out / "can.blf"))) > 0


def test_cli_user_errors_are_one_line(tmp_path):
    bad = tmp_path / "typo.toml"
    bad.write_text('description = "x"\nduration = 1.0\n[[push]]\nt = 0.5\npeek = 3\n')
    for args, needle in ((["simulate", str(bad)], "unknown key 'push[0].peek'"),
                         (["simulate", "stand", "-c", "nope"], "unknown controller 'nope'"),
                         (["simulate", "stand", "--set", "plant.Mass=1"], "plant.Mass")):
        p = subprocess.run([sys.executable, "-m", "scorpio.pipeline", *args],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1
        assert "Traceback" not in p.stderr


# --- RunDir: the one owner of a run directory ---------------------------------------------

def _copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_rundir_reads_back_what_simulate_returned(run):
    from scorpio.pipeline.sim.rundir import RunDir

    r, out = run
    rd = RunDir(out)
    assert rd.meta() == json.loads((out / "run.json").read_text())
    back = rd.result()
    pd.testing.assert_frame_equal(back.timeseries, r.timeseries)
    assert back.metrics == json.loads((out / "metrics.json").read_text())
    assert back.events == r.events and back.status == r.status and back.path == out
    assert back.headline() == {**r.headline(), "metrics": back.metrics}


@pytest.mark.parametrize("damage, why", [
    (lambda d: (d / "run.json").unlink(), "run.json missing"),
    (lambda d: (d / "run.json").write_text("{cut"), "run.json: not valid JSON"),
    (lambda d: (d / "run.json").write_text("[1, 2]"), "run.json: expected a JSON object"),
    (lambda d: (d / "run.json").write_bytes(b"\xff\xfe{}"), "run.json unreadable"),
])
def test_every_reader_of_run_json_fails_one_way(run, tmp_path, damage, why):
    from scorpio.errors import ConfigError
    from scorpio.pipeline.batch.engine import completed_row
    from scorpio.pipeline.sim.rundir import RunDir, read_run_dir

    d = _copy_run(run[1], tmp_path / "r")
    rid = RunDir(d).meta().get("batch", {}).get("run_id")
    damage(d)
    msg = f"{d}: not a run directory ({why}"
    for read in (lambda: RunDir(d).meta(), lambda: read_run_dir(d),
                 lambda: RunDir(d).read(), lambda: RunDir(d).result()):
        with pytest.raises(ConfigError) as exc:
            read()
        assert str(exc.value).startswith(msg) and "\n" not in str(exc.value)
    # the resume check never raises: a directory it cannot trust is run again
    assert completed_row(d, rid or "rid") is None


def test_resume_check_refuses_a_cut_or_grown_file(run, tmp_path):
    from scorpio.pipeline.sim.rundir import RunDir

    d = _copy_run(run[1], tmp_path / "r")
    meta = RunDir(d).meta()
    meta["batch"] = {"run_id": "rid"}
    (d / "run.json").write_text(json.dumps(meta))
    rd = RunDir(d)
    assert rd.completed("rid") is not None and rd.completed("other") is None
    for name in ("timeseries.parquet", "log.mcap", "can.blf", "metrics.json"):
        f = d / name
        data = f.read_bytes()
        f.write_bytes(data[:-1])                   # cut short by one byte
        assert rd.completed("rid") is None, name
        f.write_bytes(data + b"\n")                # grown by one byte
        assert rd.completed("rid") is None, name
        f.write_bytes(data)
        assert rd.completed("rid") is not None, name


def test_not_a_directory_and_no_timeseries_are_named(run, tmp_path):
    from scorpio.errors import ConfigError
    from scorpio.pipeline.sim.rundir import RunDir

    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(ConfigError, match=r"file\.txt: not a run directory \(not a directory\)"):
        RunDir(f).meta()
    d = _copy_run(run[1], tmp_path / "r")
    (d / "timeseries.parquet").unlink()
    with pytest.raises(ConfigError, match=r"not a run directory \(timeseries\.parquet missing\)"):
        RunDir(d).read()

"""log.mcap: reads back with the mcap library and equals the timeseries."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from synthetic import synthetic_timeseries

from scorpio.pipeline.logs.writers import mcap_writer
from scorpio.pipeline.logs.writers.mcap_writer import STREAMS, format_floats, write_mcap

EPOCH = 1_700_000_000.25
EVENTS = [
    {"kind": "release", "t": 0.5},
    {"kind": "push", "t": 2.0, "peak": 150.0, "duration": 0.3, "height": 0.8},
    {"kind": "payload", "t": 3.0, "mass": 5.0, "x": 0.1, "z": 0.4},
    {"kind": "remote", "t": 4.0, "v_target": 1.0, "yaw_rate_target": 0.2},
]
RTOL = 1e-14  # 15 significant digits (docs/logs.md)


def _read(path: Path, seeking: bool = True):
    data = path.read_bytes()
    stream = io.BytesIO(data)
    if not seeking:
        stream.seekable = lambda: False  # type: ignore[method-assign]
    reader = make_reader(stream, validate_crcs=True)
    msgs: dict[str, list] = {}
    schemas = {}
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        msgs.setdefault(channel.topic, []).append(message)
        schemas[channel.topic] = (schema, channel)
    meta = list(reader.iter_metadata()) if seeking else []
    summary = reader.get_summary() if seeking else None
    return msgs, schemas, meta, summary


def _check_stream_values(ts: pd.DataFrame, msgs: dict[str, list]) -> None:
    ctl = [c for c in ts.columns if c.startswith("ctl_")]
    for topic, _name, _desc, cols in STREAMS:
        cols = tuple(ctl) if topic == "/controller" else cols
        got = [json.loads(m.data) for m in msgs[topic]]
        assert len(got) == len(ts), topic
        np.testing.assert_allclose([g["t"] for g in got], ts["t"], rtol=RTOL, atol=0)
        for c in cols:
            key = c[4:] if c.startswith("ctl_") else c
            vals = [g[key] for g in got]
            if ts[c].dtype == bool:
                assert vals == ts[c].tolist(), c
            elif pd.api.types.is_integer_dtype(ts[c].dtype):
                assert vals == ts[c].tolist(), c
                assert all(type(v) is int for v in vals)
            else:
                np.testing.assert_allclose(vals, ts[c].to_numpy(), rtol=RTOL, atol=0,
                                           err_msg=c)


@pytest.fixture(scope="module")
def ts() -> pd.DataFrame:
    return synthetic_timeseries(1500, seed=3)


@pytest.mark.parametrize("block_rows", [16384, 100])
def test_roundtrip_equals_timeseries(tmp_path: Path, ts: pd.DataFrame, monkeypatch,
                                     block_rows: int) -> None:
    monkeypatch.setattr(mcap_writer, "BLOCK_ROWS", block_rows)  # rows serialised at a time
    path = tmp_path / "log.mcap"
    meta = {"status": "complete", "seed": 3, "start_epoch": EPOCH, "controller": {"name": "anc"}}
    n = write_mcap(path, ts, EVENTS, meta, chunk_size=64 * 1024)  # several chunks
    msgs, schemas, metas, summary = _read(path)
    assert n == 7 * len(ts) + len(EVENTS) == sum(len(v) for v in msgs.values())
    assert set(msgs) == {s[0] for s in STREAMS} | {"/events"}
    _check_stream_values(ts, msgs)
    # timestamps: start epoch + run time, ns; publish = log
    t_ns = np.int64(round(EPOCH * 1e9)) + np.rint(ts["t"].to_numpy() * 1e9).astype(np.int64)
    for topic in ("/imu", "/truth"):
        assert [m.log_time for m in msgs[topic]] == t_ns.tolist()
        assert [m.publish_time for m in msgs[topic]] == t_ns.tolist()
        assert [m.sequence for m in msgs[topic]] == list(range(len(ts)))
    # events, in order, at their onset
    assert [json.loads(m.data) for m in msgs["/events"]] == EVENTS
    assert [m.log_time for m in msgs["/events"]] == [
        int(round(EPOCH * 1e9)) + int(round(e["t"] * 1e9)) for e in EVENTS]
    # Foxglove conventions: json messages, jsonschema object schemas with typed properties
    for topic, (schema, channel) in schemas.items():
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        js = json.loads(schema.data)
        assert js["type"] == "object"
        assert all(isinstance(p["type"], str) for p in js["properties"].values()), topic
    truth = json.loads(schemas["/truth"][0].data)["properties"]
    assert truth["fallen"]["type"] == "boolean" and truth["theta"]["type"] == "number"
    enc = json.loads(schemas["/encoders"][0].data)["properties"]
    assert enc["enc_left"]["type"] == "integer"
    ctl = json.loads(schemas["/controller"][0].data)["properties"]
    assert {"theta_hat", "theta_o", "u_att"} <= set(ctl)
    # metadata record
    (record,) = metas
    assert record.name == "scorpio.run"
    assert record.metadata["status"] == "complete"
    assert json.loads(record.metadata["controller"]) == {"name": "anc"}
    # summary statistics
    assert summary.statistics.message_count == n
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 1


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_streaming_reader_and_compressions(tmp_path: Path, compression: str) -> None:
    ts = synthetic_timeseries(300, seed=1)
    path = tmp_path / "log.mcap"
    write_mcap(path, ts, EVENTS[:2], {"status": "complete"}, compression=compression)
    msgs, _, _, _ = _read(path, seeking=False)
    _check_stream_values(ts, msgs)
    assert len(msgs["/events"]) == 2
    # in the file, messages are in log-time order (not only as the reader sorts them)
    with open(path, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)


@pytest.mark.parametrize("rows", [0, 1, 37])
def test_early_end_and_flagged(tmp_path: Path, rows: int) -> None:
    ts = synthetic_timeseries(2000, seed=2).iloc[:rows].copy()
    ts.loc[ts.index[-1:], "fallen"] = True
    path = tmp_path / "log.mcap"
    # the last event lies after the end of the (interrupted) timeseries
    n = write_mcap(path, ts, EVENTS, {"status": "interrupted", "t_end": rows * 0.005})
    msgs, _, metas, _ = _read(path)
    assert n == 7 * rows + len(EVENTS)
    assert metas[0].metadata["status"] == "interrupted"
    if rows:
        _check_stream_values(ts, msgs)
    assert len(msgs["/events"]) == len(EVENTS)


def test_non_finite_become_null(tmp_path: Path) -> None:
    ts = synthetic_timeseries(50)
    ts.loc[10, "theta"] = np.nan
    ts.loc[11, "ctl_u_att"] = np.inf
    path = tmp_path / "log.mcap"
    write_mcap(path, ts, [], {"status": "failed"})
    msgs, _, _, _ = _read(path)
    truth = [json.loads(m.data) for m in msgs["/truth"]]
    ctl = [json.loads(m.data) for m in msgs["/controller"]]
    assert truth[10]["theta"] is None and ctl[11]["u_att"] is None
    assert truth[12]["theta"] == pytest.approx(ts.loc[12, "theta"], rel=RTOL)


def test_format_floats_precision() -> None:
    rng = np.random.default_rng(0)
    special = [0.0, -0.0, 1.0, -1.5, 0.1, 1e-300, 5e-324, 1e300, 9.999999999999999e22,
               123456.789, -2.5e-7, 0.005, 9.80665]
    x = np.concatenate([special, rng.standard_normal(20000) * 10.0 ** rng.integers(-30, 30,
                                                                                   20000)])
    text = format_floats(x)
    assert text.shape == (len(x), 24)
    back = np.array([json.loads(bytes(r)) for r in text])
    np.testing.assert_allclose(back, x, rtol=RTOL, atol=0)
    assert np.all(np.signbit(back) == np.signbit(x))
    assert [json.loads(bytes(r)) for r in format_floats(np.array([np.nan, -np.inf]))] == [
        None, None]


def test_no_file_on_error(tmp_path: Path, ts: pd.DataFrame, monkeypatch) -> None:
    path = tmp_path / "log.mcap"

    def boom(_data):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(mcap_writer, "_compressor", lambda _name: boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_mcap(path, ts, EVENTS, {})
    assert list(tmp_path.iterdir()) == []

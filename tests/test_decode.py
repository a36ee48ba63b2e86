"""The vectorised decoder equals cantools' decode_message, frame for frame."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
from real_data import REAL

from scorpio.errors import ConfigError
from scorpio.pipeline.logs.decode import Decoder, decode_all, load_dbc
from scorpio.pipeline.logs.readers import CanChunk, read_all

DATA = Path(__file__).resolve().parents[1] / "data"

TEST_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 Intel: 8 A
 SG_ u3 : 1|3@1+ (1,0) [0|7] "" B
 SG_ s13 : 4|13@1- (1,0) [0|0] "" B
 SG_ lin : 17|11@1+ (0.1,-40) [0|0] "degC" B
 SG_ ilin : 28|9@1- (2,-5) [0|0] "" B
 SG_ u27 : 37|27@1+ (1,0) [0|0] "" B
BO_ 257 Motorola: 8 A
 SG_ m5 : 7|5@0+ (1,0) [0|0] "" B
 SG_ ms11 : 2|11@0- (0.5,1) [0|0] "" B
 SG_ m17 : 23|17@0+ (1,0) [0|0] "" B
 SG_ ms31 : 38|31@0- (1,0) [0|0] "" B
BO_ 258 Floats: 8 A
 SG_ f32le : 0|32@1- (1,0) [0|0] "" B
 SG_ f32be : 39|32@0- (1,0) [0|0] "" B
BO_ 259 Double: 8 A
 SG_ f64 : 0|64@1- (1,0) [0|0] "" B
BO_ 260 Double_BE: 8 A
 SG_ f64be : 7|64@0- (0.5,3) [0|0] "" B
BO_ 261 U64: 8 A
 SG_ u64 : 0|64@1+ (1,0) [0|0] "" B
BO_ 262 S64: 8 A
 SG_ s64 : 0|64@1- (1,0) [0|0] "" B
BO_ 263 U64_BE: 8 A
 SG_ u64be : 7|64@0+ (1,0) [0|0] "" B
BO_ 264 S64_BE_scaled: 8 A
 SG_ s64be : 7|64@0- (0.25,-1) [0|0] "" B
BO_ 265 Short: 3 A
 SG_ mode : 0|2@1+ (1,0) [0|3] "" B
 SG_ val : 8|16@1- (0.01,0) [0|0] "" B
BO_ 2147484160 Extended: 8 A
 SG_ e : 0|16@1+ (1,0) [0|0] "" B
BO_ 320 Mux: 8 A
 SG_ sel M : 0|4@1+ (1,0) [0|0] "" B
 SG_ a m0 : 8|16@1- (0.1,0) [0|0] "" B
 SG_ b m1 : 8|12@1+ (1,0) [0|0] "" B
 SG_ c m1 : 20|20@0+ (1,0) [0|0] "" B
BO_ 400 FD64: 64 A
 SG_ wide_le : 3|64@1+ (1,0) [0|0] "" B
 SG_ wide_be : 140|64@0+ (1,0) [0|0] "" B
 SG_ wide_s : 211|61@1- (1,0) [0|0] "" B
 SG_ far : 500|12@1+ (1,0) [0|0] "" B
 SG_ far_be : 487|9@0- (1,0) [0|0] "" B
VAL_ 265 mode 0 "off" 1 "on" 2 "error" 3 "na" ;
SIG_VALTYPE_ 258 f32le : 1;
SIG_VALTYPE_ 258 f32be : 1;
SIG_VALTYPE_ 259 f64 : 2;
SIG_VALTYPE_ 260 f64be : 2;
"""


@pytest.fixture(scope="module")
def test_db(tmp_path_factory: pytest.TempPathFactory) -> cantools.database.can.Database:
    p = tmp_path_factory.mktemp("dbc") / "test.dbc"
    p.write_text(TEST_DBC)
    return load_dbc(p)


def _chunk(ids: list[int], payloads: list[bytes], ext: list[bool] | None = None) -> CanChunk:
    n = len(ids)
    width = 64 if any(len(p) > 8 for p in payloads) else 8
    data = np.zeros((n, width), np.uint8)
    for i, p in enumerate(payloads):
        data[i, : len(p)] = np.frombuffer(p, np.uint8)
    length = np.array([len(p) for p in payloads], np.uint8)
    return CanChunk(np.arange(n, dtype=np.int64) * 1000, np.array(ids, np.uint32),
                    np.array(ext or [False] * n), length.copy(), length, data,
                    np.zeros(n, np.int16), np.zeros(n, bool))


def _same(got: object, want: object) -> bool:
    """Exact equality, type included; NaN floats compared by bit pattern."""
    if isinstance(want, float):
        return isinstance(got, (float, np.floating)) and (
            np.float64(got).tobytes() == np.float64(want).tobytes() or got == want)
    return isinstance(got, (int, np.integer)) and int(got) == want


def _assert_equal_to_cantools(db: object, chunk: CanChunk) -> int:
    blocks, stats, _ = decode_all([chunk], db)
    compared = 0
    for fid, blk in blocks.items():
        ext = bool(fid & 0x80000000)
        raw_id = fid & 0x1FFFFFFF
        rows = np.flatnonzero((chunk.arbitration_id == raw_id)
                              & ((chunk.is_extended | (raw_id > 0x7FF)) == ext))
        msg = db.get_message_by_frame_id(raw_id, force_extended_id=ext)
        rows = [r for r in rows if chunk.length[r] >= msg.length]
        assert len(rows) == len(blk)
        for j, r in enumerate(rows):
            want = db.decode_message(raw_id, bytes(chunk.data[r, : chunk.length[r]]),
                                     decode_choices=False, force_extended_id=ext)
            for name, value in want.items():
                got = blk.columns[name][j]
                if msg.is_multiplexed():
                    assert float(got) == float(value), (msg.name, name, r)
                else:
                    assert _same(got.item(), value), (msg.name, name, r, got, value)
                compared += 1
    return compared


def test_real_mf4_all_frames_equal_cantools() -> None:
    chunks, report = read_all(REAL / "gnss_imu.MF4", chunk_frames=1000)
    db = load_dbc(REAL / "gnss.dbc")
    chunk = CanChunk.concat(chunks)
    assert len(chunk) == 5588
    compared = _assert_equal_to_cantools(db, chunk)
    assert compared == 34476  # every signal of every described frame
    dec = Decoder(db)
    for c in chunks:
        dec.decode_chunk(c)
    assert dict(dec.stats.unknown_ids) == {0x10: 291, 0x79B: 52, 0x7BB: 169}
    assert sum(dec.stats.decoded.values()) == 5588 - 512


def test_real_dbc_defines_messages_twice() -> None:
    dec = Decoder(REAL / "gnss.dbc")
    assert dec.by_id[9].name == dec.by_id[25].name == "gnss_imu"
    assert dec.label(9) == "gnss_imu_0x9" and dec.label(25) == "gnss_imu_0x19"


def test_random_payloads_equal_cantools(test_db: object) -> None:
    rng = np.random.default_rng(42)
    ids, payloads = [], []
    exts = []
    for msg in test_db.messages:
        if msg.is_multiplexed():
            continue
        for _ in range(400):
            exts.append(msg.is_extended_frame)
            ids.append(msg.frame_id)
            payloads.append(rng.integers(0, 256, msg.length, dtype=np.uint8).tobytes())
    # special bit patterns: all zeros, all ones, sign bits only
    for msg in test_db.messages:
        if not msg.is_multiplexed():
            for fill in (0x00, 0xFF, 0x80, 0x7F, 0x01):
                exts.append(msg.is_extended_frame)
                ids.append(msg.frame_id)
                payloads.append(bytes([fill]) * msg.length)
    order = rng.permutation(len(ids))
    chunk = _chunk([ids[i] for i in order], [payloads[i] for i in order],
                   [exts[i] for i in order])
    assert _assert_equal_to_cantools(test_db, chunk) > 10000


def test_encoded_frames_equal_cantools(test_db: object) -> None:
    """Frames encoded by cantools from values (incl. the multiplexed message)."""
    rng = np.random.default_rng(1)
    ids, payloads = [], []
    for i in range(300):
        mux = test_db.get_message_by_name("Mux")
        if i % 2:
            values = {"sel": 1, "b": int(rng.integers(0, 4096)), "c": int(rng.integers(0, 1 << 20))}
        else:
            values = {"sel": 0, "a": round(float(rng.uniform(-3000, 3000)), 1)}
        ids.append(mux.frame_id)
        payloads.append(mux.encode(values))
        intel = test_db.get_message_by_name("Intel")
        ids.append(intel.frame_id)
        payloads.append(intel.encode({"u3": int(rng.integers(0, 8)),
                                      "s13": int(rng.integers(-4096, 4096)),
                                      "lin": round(float(rng.uniform(-40, 160)), 1),
                                      "ilin": int(rng.integers(-256, 256)) * 2 - 5,
                                      "u27": int(rng.integers(0, 1 << 27))}))
        fl = test_db.get_message_by_name("Floats")
        ids.append(fl.frame_id)
        payloads.append(fl.encode({"f32le": float(rng.normal()), "f32be": float(rng.normal())}))
    chunk = _chunk(ids, payloads)
    assert _assert_equal_to_cantools(test_db, chunk) == 300 * (5 + 2) + 150 * 2 + 150 * 3


def test_types_follow_cantools_conversions(test_db: object) -> None:
    payload = bytes(range(1, 9))
    blocks, _, _ = decode_all([_chunk([256, 261, 262, 258], [payload] * 4)], test_db)
    assert blocks[256].columns["u3"].dtype == np.int64      # identity: int
    assert blocks[256].columns["ilin"].dtype == np.int64    # integer scale/offset: int
    assert blocks[256].columns["lin"].dtype == np.float64   # linear: float
    assert blocks[261].columns["u64"].dtype == np.uint64
    assert blocks[262].columns["s64"].dtype == np.int64
    assert blocks[258].columns["f32le"].dtype == np.float64


def test_unknown_short_remote_and_extended(test_db: object) -> None:
    chunk = _chunk([0x7FF, 0x7FF, 265, 265, 265, 512],
                   [b"\x01", b"", b"\x01\x02", b"\x01\x02\x03", b"\x02\x10\x00\x99",
                    b"\x05" + bytes(7)],
                   ext=[False, False, False, False, False, True])
    chunk.is_remote[3] = True
    dec = Decoder(test_db)
    blocks = dec.decode_chunk(chunk)
    assert dict(dec.stats.unknown_ids) == {0x7FF: 2}
    assert dict(dec.stats.short_frames) == {265: 1}
    assert dec.stats.remote_frames == 1
    assert len(blocks[265]) == 1 and blocks[265].columns["mode"][0] == 2  # raw, not "error"
    assert dec.choices("Short", "mode") == {0: "off", 1: "on", 2: "error", 3: "na"}
    key = 512 | 0x80000000  # extended: bit 31, as cantools and DBC files key it
    assert blocks[key].columns["e"][0] == 5 and blocks[key].name == "Extended"
    assert dec.stats.to_dict()["decoded"]["0x200x"] == 1


def test_only_selected_messages(test_db: object) -> None:
    chunk = _chunk([256, 257, 0x7FF], [bytes(8)] * 3)
    dec = Decoder(test_db, only=["Intel"])
    blocks = dec.decode_chunk(chunk)
    assert set(blocks) == {256}
    assert dict(dec.stats.unknown_ids) == {0x7FF: 1}  # 257 is known, just not wanted


def test_bad_dbc_is_config_error(tmp_path: Path) -> None:
    p = tmp_path / "bad.dbc"
    p.write_text("this is not a dbc\n")
    with pytest.raises(ConfigError, match="not a readable DBC"):
        load_dbc(p)
    with pytest.raises(ConfigError, match="not found"):
        load_dbc(tmp_path / "missing.dbc")


@pytest.mark.skipif(not (DATA / "scorpio.dbc").exists(), reason="data/scorpio.dbc not written")
def test_project_dbc_random_frames_equal_cantools() -> None:
    db = load_dbc(DATA / "scorpio.dbc")
    rng = np.random.default_rng(5)
    ids, payloads = [], []
    for msg in db.messages:
        for _ in range(300):
            ids.append(msg.frame_id)
            payloads.append(rng.integers(0, 256, msg.length, dtype=np.uint8).tobytes())
    assert _assert_equal_to_cantools(db, _chunk(ids, payloads)) > 1000

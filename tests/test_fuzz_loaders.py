"""Property-based mutation of every hand-written file the project loads.

Valid files (the shipped scenarios, controller parameters and signal maps, a small batch,
a baseline made by ``make_baseline``) are parsed, mutated once — a key removed, an extra
key added, a value replaced by one of another type, a number replaced by an extreme
(huge, negative, zero, NaN, infinite) — written back, and loaded the way the project loads
them. Every case must either load (the mutation left a valid file) or raise a one-line
:class:`~scorpio.errors.ConfigError` naming the file and the mutated key; any other
exception is a bug. A few cases also go through the command line.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scorpio.errors import ConfigError, one_line

pytest_plugins = ["fuzz_report"]

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def record(*args: object) -> None:
    import fuzz_report

    fuzz_report.record(*args)


# ------------------------------------------------------------------ TOML writing

def _toml_key(k: str) -> str:
    return json.dumps(k)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_dumps(doc: dict) -> str:
    """A TOML document of ``doc`` (every value inline; enough for the loaders)."""
    return "".join(f"{_toml_key(k)} = {toml_value(v)}\n" for k, v in doc.items())


# ------------------------------------------------------------------ mutations

def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path of a parsed document (tables, lists and values)."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) \
        if isinstance(doc, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out += paths(v, prefix + (k,))
    return out


def tables(doc: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if isinstance(doc, dict) else []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) \
        if isinstance(doc, list) else ()
    for k, v in items:
        out += tables(v, prefix + (k,))
    return out


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


KEY_TEXT = st.text(st.characters(max_codepoint=0xFFFF, blacklist_categories=("Cs",)),
                   min_size=1, max_size=12)
SCALARS = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), KEY_TEXT)
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=3),
                   st.dictionaries(KEY_TEXT, SCALARS, max_size=2))
EXTREMES = st.sampled_from([0, -1, -1e300, 1e300, -1.7e308, 1.7e308, 2**63 - 1, -(2**63), 1e-300,
                            float("nan"), float("inf"), float("-inf"), -0.0, 1e6, -1e6])


@st.composite
def mutation(draw: Any, doc: dict) -> tuple[str, tuple, Any]:
    """(kind, path, value) of one mutation of ``doc``."""
    kind = draw(st.sampled_from(["missing", "extra", "wrong_type", "range"]))
    if kind == "extra":
        where = draw(st.sampled_from(tables(doc)))
        return kind, where + ("zz_" + draw(KEY_TEXT),), draw(VALUES)
    all_paths = paths(doc)
    if kind == "range":
        nums = [p for p in all_paths if isinstance(_get(doc, p), (int, float))
                and not isinstance(_get(doc, p), bool)]
        if nums:
            return kind, draw(st.sampled_from(nums)), draw(EXTREMES)
        kind = "wrong_type"
    path = draw(st.sampled_from(all_paths))
    if kind == "missing":
        return kind, path, None
    old = _get(doc, path)
    value = draw(VALUES.filter(lambda v: type(v) is not type(old)
                               and not (isinstance(v, (int, float))
                                        and isinstance(old, float)
                                        and not isinstance(v, bool))))
    return kind, path, value


def apply(doc: Any, mut: tuple[str, tuple, Any]) -> Any:
    import copy

    kind, path, value = mut
    doc = copy.deepcopy(doc)
    parent = _get(doc, path[:-1])
    if kind == "missing":
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return doc


def key_names(path: tuple) -> list[str]:
    return [str(k) for k in path if not isinstance(k, int)]


def check_error(exc: BaseException, path_file: Path, mut: tuple) -> str:
    """The error must be a one-line ConfigError naming the file and the key."""
    assert isinstance(exc, ConfigError), (
        f"{type(exc).__name__} instead of ConfigError for {mut}: {exc}")
    msg = str(exc)
    assert "\n" not in msg and "\r" not in msg, f"multi-line message for {mut}: {msg!r}"
    assert str(path_file) in msg, f"file not named for {mut}: {msg}"
    names = [one_line(n) for n in key_names(mut[1])]  # line breaks are shown escaped
    # a removed key may surface where it is referenced (a variant used by 'controllers')
    named = any(n in msg for n in names) or (mut[0] == "missing" and "key '" in msg)
    assert not names or named, f"key {names} not named: {msg}"
    return "ConfigError"


def run_case(target: str, loader: Any, doc: dict, mut: tuple, path: Path,
             dump: Any = toml_dumps) -> str:
    bad = apply(doc, mut)
    path.write_text(dump(bad))
    try:
        loader(path)
    except Exception as exc:  # noqa: BLE001 - anything but a ConfigError is a finding
        outcome = check_error(exc, path, mut)
    else:
        assert mut[0] != "extra", f"an unknown key was accepted: {mut}"
        outcome = "valid"
    record("loaders", target, f"{mut[0]}: {outcome}")
    return outcome


def _fuzz_file(target: str, loader: Any, doc: dict, path: Path, dump: Any = toml_dumps,
               n: int = 60) -> None:
    @settings(SETTINGS, max_examples=n)
    @given(data=st.data())
    def case(data: Any) -> None:
        run_case(target, loader, doc, data.draw(mutation(doc)), path, dump)

    case()


def _toml(p: Path) -> dict:
    import tomllib

    return tomllib.loads(p.read_text())


# ------------------------------------------------------------------ the loaders

@pytest.mark.parametrize("name", ["push_150N", "cog_change", "drive"])
def test_scenario_files(name: str, tmp_path: Path) -> None:
    from scorpio.pipeline.sim import scenario
    def load(p: Path) -> None:
        sc = scenario.load_resolved(p, seed=0)
        scenario.profiles(sc)

    _fuzz_file("scenario", load, _toml(DATA / "scenarios" / f"{name}.toml"),
               tmp_path / f"{name}.toml", n=40)


@pytest.mark.parametrize("name", ["anc", "pid", "lqr"])
def test_controller_parameter_files(name: str, tmp_path: Path) -> None:
    from scorpio.controllers import make_controller

    doc = _toml(DATA / "controllers" / f"{name}.toml")
    path = tmp_path / f"{name}.toml"

    @settings(SETTINGS, max_examples=40)
    @given(data=st.data())
    def case(data: Any) -> None:
        mut = data.draw(mutation(doc))
        run_case(f"controller params ({name})", lambda p: make_controller(name, params_file=p),
                 doc, mut, path)

    case()


def test_extreme_lqr_weight_is_a_config_error(tmp_path: Path) -> None:
    from scorpio.controllers import make_controller

    doc = _toml(DATA / "controllers" / "lqr.toml")
    path = tmp_path / "lqr.toml"
    run_case("controller params (lqr)", lambda p: make_controller("lqr", params_file=p),
             doc, ("range", ("lqr", "q_x"), 1e300), path)


BATCH = {
    "description": "fuzzed batch",
    "scenarios": ["stand", "push_150N"],
    "controllers": ["pid", "anc_no_cog"],
    "seeds": [0, 1],
    "logs": "none",
    "variants": {"anc_no_cog": {"controller": "anc", "set": {"cog.enabled": False}}},
    "grid": {"duration": [1.5, 2.0]},
    "random": {"count": 2, "plant.M": {"uniform": [160.0, 190.0]}},
}


def test_batch_files(tmp_path: Path) -> None:
    from scorpio.pipeline.batch import spec as batch_spec
    _fuzz_file("batch", batch_spec.load, BATCH, tmp_path / "fuzzed.toml", n=60)


@pytest.mark.parametrize("name", ["scorpio", "css_gnss_imu", "scorpio_mcap"])
def test_signal_map_files(name: str, tmp_path: Path) -> None:
    from scorpio.pipeline.logs.signal_map import load_signal_map

    _fuzz_file("signal map", load_signal_map, _toml(DATA / "signal_maps" / f"{name}.toml"),
               tmp_path / f"{name}.toml", n=40)


def _results() -> pd.DataFrame:
    return pd.DataFrame({
        "label": ["stand/anc/s0", "push_150N/pid/s0"], "status": ["complete", "complete"],
        "fell": [False, False], "m.peak_pitch_error": [0.01, 0.05],
        "m.iae_pitch": [0.002, 0.009], "m.peak_current": [12.0, 30.0]})


def test_baseline_files(tmp_path: Path) -> None:
    from scorpio.pipeline.analysis import regression as check
    df = _results()
    doc = check.make_baseline(df, "ci", "spec", "code", check.load_tolerances())

    def load(p: Path) -> None:
        base = check.load_baseline(p)
        check.check_against_baseline(df, base, str(p))

    _fuzz_file("baseline", load, doc, tmp_path / "ci.json",
               dump=lambda d: json.dumps(d, indent=1), n=80)


def test_eso_error_names_the_file(tmp_path: Path) -> None:
    from scorpio.controllers import make_controller

    doc = _toml(DATA / "controllers" / "anc.toml")
    path = tmp_path / "anc.toml"
    path.write_text(toml_dumps(apply(doc, ("range", ("eso", "beta01"), 0))))
    with pytest.raises(ConfigError) as err:
        make_controller("anc", params_file=path)
    check_error(err.value, path, ("range", ("eso", "beta01"), 0))


HUGE_SPAN = {"uniform": [-1.7e308, 1.7e308]}  # finite bounds, infinite hi - lo


def test_random_ranges_of_infinite_span_are_config_errors(tmp_path: Path) -> None:
    """Found by these tests: numpy's uniform() raised OverflowError out of both loaders."""
    from scorpio.pipeline.batch import spec as batch_spec
    from scorpio.pipeline.sim import scenario
    doc = _toml(DATA / "scenarios" / "push_150N.toml")
    mut = ("wrong_type", ("push", 0, "peak"), HUGE_SPAN)
    run_case("scenario", lambda p: scenario.load_resolved(p, seed=0), doc, mut,
             tmp_path / "span.toml")
    mut = ("wrong_type", ("random", "plant.M"), HUGE_SPAN)
    run_case("batch", batch_spec.load, BATCH, mut, tmp_path / "span_batch.toml")


def test_a_key_with_a_line_break_gives_a_one_line_error(tmp_path: Path) -> None:
    """Found by these tests: a quoted key holding a newline made a two-line message."""
    from scorpio.pipeline.sim import scenario
    doc = _toml(DATA / "scenarios" / "stand.toml")
    assert run_case("scenario", scenario.load, doc, ("extra", ("zz\nsecond line",), 1),
                    tmp_path / "nl.toml") == "ConfigError"


# ------------------------------------------------------------------ through the CLI

CLI_CASES = [
    ("missing", ("duration",), None),
    ("extra", ("zz_typo",), 1.0),
    ("wrong_type", ("push", 0, "peak"), "strong"),
    ("range", ("initial", "theta"), 1e300),
    ("range", ("dt",), float("nan")),
    ("extra", ("zz\nsecond line",), 1),
]


def test_cli_reports_bad_scenarios_on_one_line(tmp_path: Path) -> None:
    doc = _toml(DATA / "scenarios" / "push_150N.toml")
    procs = []
    for i, mut in enumerate(CLI_CASES):
        p = tmp_path / f"bad{i}.toml"
        p.write_text(toml_dumps(apply(doc, mut)))
        procs.append((mut, p, subprocess.Popen(
            [sys.executable, "-m", "scorpio.pipeline", "simulate", str(p), "--out",
             str(tmp_path / f"run{i}")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, cwd=tmp_path)))
    for mut, p, proc in procs:
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 2, (mut, out, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert str(p) in err and one_line(key_names(mut[1])[-1]) in err, err
        assert not (tmp_path / f"run{procs.index((mut, p, proc))}").exists()
        record("loaders", "scenario via `scorpio simulate`", "exit 2, one line")

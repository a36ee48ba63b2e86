"""Untrusted input: no reader or loader evaluates code from a file; FMU archives are
unpacked only inside their own directory.

The source check parses every module of the project (``scorpio/``, ``controllers/``,
``pipeline/``, ``fmu/``) with :mod:`ast` — so that docstrings and comments do not count —
and fails on any call or import that can run code taken from data: ``pickle`` and its
relatives, ``eval``/``exec``/``compile`` (of anything but a string literal),
``yaml.load`` without a safe loader, ``subprocess`` with ``shell=True``,
``os.system``/``os.popen``, ``pandas.read_pickle``, ``numpy.load(..., allow_pickle=True)``.
"""

from __future__ import annotations

import ast
import zipfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scorpio.errors import FMUError

pytest_plugins = ["fuzz_report"]

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("scorpio", "controllers", "pipeline", "fmu")
BANNED_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "shelve", "marshal",
                  "jsonpickle", "joblib"}
BANNED_CALLS = {"eval", "exec", "compile", "__import__", "execfile"}
BANNED_ATTRS = {("os", "system"), ("os", "popen"), ("pd", "read_pickle"),
                ("pandas", "read_pickle"), ("yaml", "unsafe_load"), ("yaml", "full_load")}
#: uses that do not evaluate file content, with the reason (module path -> names)
ALLOWED: dict[str, set[str]] = {}


def record(*args: object) -> None:
    import fuzz_report

    fuzz_report.record(*args)


def _name(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_name(node.value)}.{node.attr}"
    return ""


def findings(path: Path, root: Path = ROOT) -> list[str]:
    """Code-evaluating uses in one module, as 'file:line: what'."""
    tree = ast.parse(path.read_text(), filename=str(path))
    rel = path.relative_to(root).as_posix()
    out = []
    for node in ast.walk(tree):
        where = f"{rel}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in BANNED_MODULES:
                    out.append(f"{where}: import {a.name}")
        elif isinstance(node, ast.ImportFrom):
            if (node.module or "").split(".")[0] in BANNED_MODULES:
                out.append(f"{where}: from {node.module} import ...")
        elif isinstance(node, ast.Call):
            name = _name(node.func)
            kw = {k.arg: k.value for k in node.keywords if k.arg}
            # a string literal is code written in the module, not taken from a file
            # (pipeline/cli/entry.py's exec(""))
            literal = (len(node.args) == 1 and isinstance(node.args[0], ast.Constant)
                       and isinstance(node.args[0].value, str))
            if name in BANNED_CALLS and not literal:
                out.append(f"{where}: {name}()")
            if tuple(name.rsplit(".", 1)) in BANNED_ATTRS:
                out.append(f"{where}: {name}()")
            if name.endswith("yaml.load") or name == "load" and "Loader" in kw:
                loader = _name(kw.get("Loader", ast.Constant(None)))
                if "Safe" not in loader:
                    out.append(f"{where}: {name}() without a safe loader")
            shell = kw.get("shell")
            if isinstance(shell, ast.Constant) and shell.value is True:
                out.append(f"{where}: {name}(shell=True)")
            allow = kw.get("allow_pickle")
            if isinstance(allow, ast.Constant) and allow.value is True:
                out.append(f"{where}: {name}(allow_pickle=True)")
    return [f for f in out if f.split(":")[0] not in ALLOWED
            or not any(a in f for a in ALLOWED[f.split(":")[0]])]


def test_checker_finds_what_it_looks_for(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("import pickle\nfrom marshal import loads\nimport subprocess, yaml\n"
                     "eval(open('x').read())\nexec('')\nsubprocess.run('ls', shell=True)\n"
                     "yaml.load(open('x'))\n"
                     "import numpy as np\nnp.load('x', allow_pickle=True)\n"
                     "yaml.load(open('x'), Loader=yaml.SafeLoader)\n")
    found = findings(probe, tmp_path)
    assert len(found) == 6, found


def test_no_reader_or_loader_evaluates_code_from_a_file() -> None:
    files = sorted(f for d in SOURCES for f in (ROOT / d).rglob("*.py"))
    assert len(files) > 40
    found = [x for f in files for x in findings(f)]
    for f in files:
        record("untrusted", "source modules scanned (pickle, eval, exec, yaml.load, "
               "shell=True, ...)", "clean" if not findings(f) else "FOUND", None)
    assert not found, "\n".join(found)


def test_code_in_a_config_string_is_never_run(tmp_path: Path) -> None:
    """A scenario, parameter file and signal map whose strings hold Python code load as
    data (or are refused) and run nothing."""
    from scorpio.pipeline.logs.signal_map import load_signal_map
    from scorpio.pipeline.sim import scenario

    flag = tmp_path / "pwned"
    code = f"__import__('pathlib').Path({str(flag)!r}).touch()"
    sc = tmp_path / "evil.toml"
    sc.write_text(f'description = "{code}"\nduration = 0.1\n')
    assert scenario.load(sc)["description"] == code
    sm = tmp_path / "evil_map.toml"
    sm.write_text(f'[map]\nname = "x"\nsource = "can"\n[channels.acc_x]\nmessage = "{code}"\n'
                  f'signal = "s"\nunit = "m/s^2"\n')
    load_signal_map(sm)
    ov = tmp_path / "evil_scenario.toml"
    ov.write_text('description = "x"\nduration = "' + code + '"\n')
    with pytest.raises(Exception) as err:
        scenario.load(ov)
    assert type(err.value).__name__ == "ConfigError"
    assert not flag.exists()
    record("untrusted", "code in config strings", "loaded as data, not run", None)


# ------------------------------------------------------------------ FMU archives

EVIL = st.one_of(
    st.sampled_from(["../evil.txt", "../../evil.txt", "binaries/../../evil.txt",
                     "/tmp/evil.txt", "/evil.txt", "resources/../../../evil.txt",
                     "..\\evil.txt", "C:\\evil.txt", "C:evil.txt", "./../evil.txt",
                     "resources/./../../evil.txt", "a/b/../../../evil.txt"]),
    st.lists(st.sampled_from(["..", "a", ".", "resources"]), min_size=1, max_size=5).map(
        lambda parts: "/".join(parts + ["evil.txt"])).filter(lambda n: ".." in n.split("/")
                                                              or n.startswith("/")),
)


def _evil_fmu(path: Path, name: str) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
        zf.writestr(name, "escaped")


def _escaped(root: Path) -> list[Path]:
    return [p for p in root.rglob("evil.txt")]


@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=EVIL)
def test_safe_extract_refuses_entries_outside_the_fmu(tmp_path: Path, name: str) -> None:
    from scorpio.fmu.build import safe_extract

    case = tmp_path / f"case{abs(hash(name)) % 10**8}"
    case.mkdir(exist_ok=True)
    fmu = case / "evil.fmu"
    _evil_fmu(fmu, name)
    dest = case / "deep" / "unzip"
    dest.mkdir(parents=True, exist_ok=True)
    with pytest.raises(FMUError, match="refusing to extract") as err:
        safe_extract(fmu, dest)
    assert "\n" not in str(err.value)
    assert not _escaped(case) and not Path("/tmp/evil.txt").exists()
    assert not any(dest.iterdir())  # nothing was unpacked before the refusal
    record("untrusted", "FMU archive with an escaping entry: safe_extract", "refused", None)


@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=EVIL)
def test_the_runner_refuses_an_escaping_fmu(tmp_path: Path, name: str,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """``scorpio.fmu.driver.extracted`` (what ``simulate`` and batches use) and ``simulate``."""
    from scorpio.fmu.driver import extracted
    from scorpio.pipeline.sim.runner import simulate

    case = tmp_path / f"case{abs(hash(name)) % 10**8}"
    case.mkdir(exist_ok=True)
    cache = case / "cache"
    monkeypatch.setenv("SCORPIO_CACHE", str(cache))
    fmu = case / "evil.fmu"
    _evil_fmu(fmu, name)
    with pytest.raises(FMUError, match="refusing to extract"):
        extracted(fmu)
    with pytest.raises(FMUError, match="refusing to extract") as err:
        simulate("stand", "pid", 0, {"duration": 0.1}, fmu=fmu, out=case / "run")
    assert "\n" not in str(err.value)
    unpacked = cache / "unpacked"
    assert not unpacked.exists() or not any(unpacked.iterdir())  # no half-unpacked entry
    assert not _escaped(case) and not (case / "run").exists()
    record("untrusted", "FMU archive with an escaping entry: runner (driver.extracted)",
           "refused", None)


def test_a_file_that_is_not_a_zip_is_a_one_line_fmu_error(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    from scorpio.fmu.driver import extracted

    monkeypatch.setenv("SCORPIO_CACHE", str(tmp_path / "cache"))
    p = tmp_path / "notzip.fmu"
    p.write_bytes(b"PK\x03\x04 definitely not a zip")
    with pytest.raises(FMUError, match="not an FMU"):
        extracted(p)


# ------------------------------------------------------------ names from data (issue 14)

NAME_SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                         suppress_health_check=[HealthCheck.function_scoped_fixture])
#: text a DBC, a batch spec, a scenario or a log can put where a file name is made
HOSTILE = st.one_of(
    st.text(max_size=300),
    st.lists(st.sampled_from(["..", ".", "/", "\\", "x", "~", "$HOME", "\x00", "\n", "CON",
                              ":", "é", " "]), max_size=40).map("".join),
)


def test_names_from_data_stay_inside_the_output(tmp_path: Path) -> None:
    from scorpio.pipeline.output import inside, safe_name

    out = tmp_path / "out"
    out.mkdir()

    @NAME_SETTINGS
    @given(names=st.lists(HOSTILE, min_size=1, max_size=5))
    def case(names: list[str]) -> None:
        taken: set[str] = set()
        made = [safe_name(n, taken) for n in names]
        for m in made:
            p = inside(out, m + ".parquet")
            assert p.parent == out and p.resolve().parent == out.resolve(), (names, m)
        assert len({m.casefold() for m in made}) == len(made), made  # collisions unique
        record("untrusted", "names from data: safe_name + inside", "inside the output",
               None)

    case()


def test_dbc_message_names_never_leave_decodes_output(tmp_path: Path) -> None:
    """`scorpio decode`'s file names come from the DBC (cantools takes a message's name
    from its SystemMessageLongSymbol attribute when it is there)."""
    from test_output_policy import dbc_with_long_names

    from scorpio.pipeline.cli.logs import decode_to_parquet

    log = tmp_path / "a.log"
    log.write_text("(1.000000) can0 100#0102030405060708\n"
                   "(1.010000) can0 101#0102030405060708\n")
    work = tmp_path / "w" / "v"
    work.mkdir(parents=True)

    k = [0]

    @settings(NAME_SETTINGS, max_examples=40)
    @given(a=HOSTILE, b=HOSTILE)
    def case(a: str, b: str) -> None:
        k[0] += 1
        dbc = tmp_path / "x.dbc"
        dbc.write_text(dbc_with_long_names(a, b))
        out = work / f"o{k[0]}"
        try:
            summary = decode_to_parquet(log, dbc, out, progress=False, force=True)
        except Exception as exc:  # noqa: BLE001 - only a one-line project error is fine
            from scorpio.errors import ScorpioError

            assert isinstance(exc, ScorpioError), f"{type(exc).__name__}: {exc}"
            record("untrusted", "names from data: DBC message names (decode)",
                   "refused, one line", None)
            return
        files = sorted(p.name for p in out.iterdir() if p.name != ".scorpio-output")
        assert len(files) == len(summary["files"]) == 2, files
        assert sorted(tmp_path.iterdir()) == sorted(
            [tmp_path / "a.log", tmp_path / "w", tmp_path / "x.dbc"])
        assert [p.name for p in (tmp_path / "w").iterdir()] == ["v"]
        assert all(p.name.startswith("o") and p.is_dir() for p in work.iterdir())
        record("untrusted", "names from data: DBC message names (decode)",
               "inside the output", None)

    case()


# ------------------------------------------------------------ the output policy (issue 14)

STATES = ("missing", "empty", "user files", "a file", "a symlink", "own marker",
          "other command's marker")


def test_output_policy_never_touches_what_scorpio_did_not_write(tmp_path: Path) -> None:
    from scorpio.errors import ConfigError
    from scorpio.pipeline.output import MARKER, claim_output, marked_by

    k = [0]

    @settings(NAME_SETTINGS, max_examples=120)
    @given(state=st.sampled_from(STATES), force=st.booleans(),
           command=st.sampled_from(["simulate", "reanalyze", "compare", "decode", "batch"]),
           input_inside=st.booleans())
    def case(state: str, force: bool, command: str, input_inside: bool) -> None:
        k[0] += 1
        root = tmp_path / str(k[0])
        root.mkdir()
        out = root / "out"
        other = "paper" if command != "paper" else "decode"
        if state != "missing" and state not in ("a file", "a symlink"):
            out.mkdir()
        if state == "user files":
            (out / "thesis.txt").write_text("data")
        elif state == "a file":
            out.write_text("data")
        elif state == "a symlink":
            (root / "target").mkdir()
            (root / "target" / "thesis.txt").write_text("data")
            out.symlink_to(root / "target")
        elif state == "own marker":
            (out / MARKER).write_text(f"scorpio {command}\n")
            (out / "old.md").write_text("x")
        elif state == "other command's marker":
            (out / MARKER).write_text(f"scorpio {other}\n")
            (out / "old.md").write_text("x")
        inputs = [out / "in.mcap"] if input_inside else []
        before = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
        try:
            claim_output(out, command, force=force, inputs=inputs)
            outcome = "claimed"
        except ConfigError as exc:
            assert "\n" not in str(exc)
            outcome = "refused, one line"
        after = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
        user = [p for p in before if "thesis.txt" in p or p in ("out",)]
        assert all(p in after for p in user), (state, force, before, after)
        if state in ("user files", "a file", "a symlink") or input_inside:
            assert outcome == "refused, one line", (state, force, input_inside)
            assert after == before
        elif state == "other command's marker" and not force:
            assert outcome == "refused, one line" and after == before
        else:
            assert outcome == "claimed" and marked_by(out) in (command, other)
        record("untrusted", f"output policy: --out {state}"
               + (", an input inside" if input_inside else ""), outcome, None)

    case()

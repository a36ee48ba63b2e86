"""scorpio.config.load_toml: parsed files are cached by content, never stale or shared."""

import pytest

from scorpio.config import load_toml
from scorpio.errors import ConfigError


def test_an_edited_file_is_seen_even_at_the_same_size_and_instant(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("x = 1\n")
    assert load_toml(p) == {"x": 1}
    p.write_text("x = 2\n")               # same size, within the same mtime tick
    assert load_toml(p) == {"x": 2}


def test_each_caller_gets_its_own_copy(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("[t]\nv = [1, 2]\n")
    first = load_toml(p)
    first["t"]["v"].append(3)
    assert load_toml(p) == {"t": {"v": [1, 2]}}


@pytest.mark.parametrize(("content", "expected"), [
    (b"x = = 1\n", "not valid TOML"),
    (b"\xff\xfe x = 1", "not a text file"),
])
def test_bad_files_are_one_line_errors_naming_the_file(tmp_path, content, expected):
    p = tmp_path / "bad.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=expected) as err:
        load_toml(p)
    assert str(p) in str(err.value) and "\n" not in str(err.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_toml(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_toml(tmp_path)


@pytest.mark.parametrize(("text", "expected"), [
    ("k=0.5", ("k", 0.5)), (" k = 3 ", ("k", 3)), ("k=1e-5", ("k", 1e-5)),
    ("k=true", ("k", True)), ("k=True", ("k", "True")), ("name=abc", ("name", "abc")),
    ("k=[1, 2]", ("k", [1, 2])), ("k=a=b", ("k", "a=b")),
])
def test_the_one_set_rule_reads_a_toml_value(text, expected):
    from scorpio.config import parse_assignment

    assert parse_assignment(text) == expected


@pytest.mark.parametrize("text", ["k", "=1", " =1"])
def test_set_without_a_key_is_a_one_line_error(text):
    from scorpio.config import parse_assignments

    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_assignments([text])


def test_reanalyze_checks_set_values_against_the_anc_schema():
    """The same values a controller file accepts; the same refusals (one rule)."""
    from scorpio.config import parse_assignments
    from scorpio.pipeline.reanalysis import resolve_params

    params, _ = resolve_params({}, parse_assignments(["kf.gate=0", "cog.enabled=false",
                                                      "kf.gate=2.5"]))
    assert params["kalman"]["gate"] == 2.5 and params["cog"]["enabled"] is False
    for bad in ("cog.enabled=True", "cog.enabled=1", "kf.gate=nan", "kf.gate=abc"):
        with pytest.raises(ConfigError, match=f"--set {bad.split('=')[0]}"):
            resolve_params({}, parse_assignments([bad]))


# ------------------------------------------------------------ --set keys that name nothing

def _set_error(capsys, *args: str) -> str:
    """The one-line error of a command refusing a ``--set`` (exit 2), before any run (the
    CLI's own ``main`` in this process: the refusal comes before anything is run)."""
    from scorpio.pipeline.cli.app import main

    with pytest.raises(SystemExit) as exit_:
        main(list(args))
    err = capsys.readouterr().err
    assert exit_.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(("sets", "needles"), [
    # a mistyped variant must not leave every run unchanged and pass the check
    (["anx:ctl.attitude.k1=5"], ["'anx'", "did you mean 'anc'?", "valid: anc, pid, lqr"]),
    (["anc:ctl.attitude.kk=5"], ["anc:ctl.attitude.kk", "unknown key 'attitude.kk'",
                                 "did you mean 'ctl.attitude.k"]),
    (["anc:attitude.k1=5"], ["needs the prefix 'ctl.'", "--set anc:ctl.attitude.k1=VALUE"]),
    # a key of one controller given to every run: the message says which prefix limits it
    (["ctl.attitude.k1=5"], ["a parameter of anc only, not of pid, lqr",
                             "e.g. --set anc:ctl.attitude.k1=VALUE", "prefixes: anc, pid"]),
    (["pid:ctl.attitude.kp=5", "--set", "lqr:duraton=3"], ["lqr:duraton",
                                                          "did you mean 'duration'?"]),
])
def test_check_refuses_a_set_that_names_no_variant_or_key(capsys, sets, needles):
    line = _set_error(capsys, "check", "--set", *sets)
    for n in needles:
        assert n in line, line


@pytest.mark.parametrize(("sets", "needles"), [
    ("ctl.attitude.kk=5", ["unknown key 'attitude.kk'", "did you mean 'ctl.attitude.k"]),
    ("attitude.k1=5", ["needs the prefix 'ctl.'", "--set ctl.attitude.k1=VALUE"]),
    ("M=180", ["needs the prefix 'plant.'", "--set plant.M=VALUE"]),
    ("plant.Mass=1", ["plant.Mass", "not a plant parameter"]),
    ("duraton=3", ["unknown key", "did you mean 'duration'?", "ctl.KEY", "plant.KEY"]),
])
def test_simulate_refuses_a_set_that_names_no_key(capsys, tmp_path, sets, needles):
    line = _set_error(capsys, "simulate", "stand", "--set", sets, "--out", str(tmp_path / "r"))
    for n in needles:
        assert n in line, line
    assert not (tmp_path / "r").exists()


def test_reanalyze_set_keys_say_the_closest_key():
    from scorpio.config import parse_assignments
    from scorpio.pipeline.reanalysis import resolve_params

    for bad, needle in (("kf.gat=1", "did you mean 'kf.gate'?"),
                        ("gate=1", "needs the prefix 'kf.'"),
                        ("kalman.gate=1", "keys are kf.KEY")):
        with pytest.raises(ConfigError, match=needle) as err:
            resolve_params({}, parse_assignments([bad]))
        assert "\n" not in str(err.value)


def test_check_set_keys_rules():
    from scorpio.config import SetPrefix, check_set_keys

    fams = [SetPrefix("a.", "thing", "a.x=1", ("x", "y.z")), SetPrefix("any.", "free", "any.q=1"),
            SetPrefix("", "top key", "t=1", ("t", "push"))]
    check_set_keys({"a.x": 1, "a.y.z": 2, "any.whatever": 3, "t": 4, "push.0.peak": 5}, fams)
    for bad in ("a.w", "b", "x", "push0"):
        with pytest.raises(ConfigError, match=f"--set {bad}: "):
            check_set_keys({bad: 1}, fams)

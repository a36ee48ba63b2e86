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

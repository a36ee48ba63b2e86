"""Parameter files: loading, validation, dotted overrides, the factory."""

import re

import pytest

from scorpio.controllers import CONTROLLERS, make_controller
from scorpio.controllers.params import SCHEMAS, default_file, documented_keys, load_params
from scorpio.errors import ConfigError
from scorpio.fmu.variables import default_parameters


@pytest.mark.parametrize("name", CONTROLLERS)
def test_shipped_files_load_and_robot_matches_plant(name):
    p = load_params(name)
    plant = default_parameters()
    assert p["robot"]["r"] == plant["r"]
    assert p["robot"]["enc_cpr"] == plant["enc_cpr"]
    assert p["robot"]["dt"] == 0.005
    assert p["robot"]["i_max"] == plant["I_max"]


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_key_in_file_is_commented_and_known(name):
    text = default_file(name).read_text()
    keys = documented_keys(SCHEMAS[name])
    table = None
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("["):
            table = s.strip("[]")
        elif s and not s.startswith("#"):
            key = s.split("=")[0].strip()
            assert f"{table}.{key}" in keys
            assert "#" in s, f"{name}.toml: {table}.{key} has no comment"
    for f in keys.values():
        assert f.doc


def test_unknown_key_names_file_and_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(default_file("pid").read_text().replace("kd = ", "kdd = "))
    with pytest.raises(ConfigError, match=re.escape(str(p)) + ".*unknown key 'attitude.kdd'"):
        make_controller("pid", params_file=p)


def test_wrong_type_and_range(tmp_path):
    p = tmp_path / "t.toml"
    text = default_file("pid").read_text()
    head, tail = text.split("[steering]", 1)
    tail = re.sub(r"\nkp = [^#]*#", '\nkp = "high" #', tail, count=1)
    p.write_text(head + "[steering]" + tail)
    with pytest.raises(ConfigError, match=re.escape(str(p)) +
                       r": key 'steering.kp': expected a number >= 0.0, got 'high'"):
        load_params("pid", p)
    with pytest.raises(ConfigError,
                       match=r"key 'velocity.window': expected an integer in \[1, 1000\], got 0"):
        load_params("pid", overrides={"velocity.window": 0})
    with pytest.raises(ConfigError, match=r"key 'eso.b': expected a number <= "):
        load_params("anc", overrides={"eso.b": 0.24})


def test_dotted_overrides():
    p = load_params("anc", overrides={"attitude.k1": 40.0, "eso.enabled": False})
    assert p["attitude"]["k1"] == 40.0 and p["eso"]["enabled"] is False
    c = make_controller("anc", {"attitude.k1": 40})
    assert c.att.k1 == 40.0
    with pytest.raises(ConfigError, match="unknown key 'attitude.k9'"):
        load_params("anc", overrides={"attitude.k9": 1.0})
    with pytest.raises(ConfigError, match="unknown key 'nope'"):
        load_params("anc", overrides={"nope.k1": 1.0})
    with pytest.raises(ConfigError, match="is a table"):
        load_params("anc", overrides={"attitude": 1.0})


def test_factory_unknown_name_lists_names():
    with pytest.raises(ConfigError, match="anc, pid, lqr"):
        make_controller("mpc")


def test_missing_file():
    with pytest.raises(ConfigError, match="file not found"):
        make_controller("anc", params_file="/nonexistent/anc.toml")


def test_unstable_eso_override_refused():
    with pytest.raises(ConfigError, match="unstable"):
        make_controller("anc", {"eso.beta01": 1000.0, "eso.beta02": 1e5, "eso.beta03": 1e7})

"""Scenario files: validation errors name the file and key; draws follow the seed."""

import numpy as np
import pytest

from scorpio.errors import ConfigError
from scorpio.pipeline.sim import scenario as sc

SHIPPED = ("mode_switch", "push_150N", "cog_change", "mode_switch_loaded", "push_loaded",
           "drive", "stand")


def test_every_paper_experiment_is_shipped():
    assert set(SHIPPED) <= set(sc.available())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_sample(name):
    s = sc.load_resolved(name, seed=1)
    p = sc.profiles(s)
    assert len(p.F_push) == s.n_steps == round(s.duration / s.dt)
    assert all(a["t"] <= b["t"] for a, b in zip(p.events, p.events[1:], strict=False))


def write(tmp_path, text):
    f = tmp_path / "s.toml"
    f.write_text(text)
    return f


def test_unknown_key_names_file_and_key(tmp_path):
    f = write(tmp_path, 'description = "x"\nduration = 1.0\ndurration = 2.0\n')
    with pytest.raises(ConfigError, match=r"s\.toml: unknown key 'durration'"):
        sc.load(f)


def test_unknown_event_key_and_bad_type(tmp_path):
    f = write(tmp_path, 'description = "x"\nduration = 1.0\n[[push]]\nt = 0.5\npeak = 1\n'
                        'heigth = 1.0\n')
    with pytest.raises(ConfigError, match=r"unknown key 'push\[0\]\.heigth'"):
        sc.load(f)
    f = write(tmp_path, 'description = "x"\nduration = "long"\n')
    with pytest.raises(ConfigError, match=r"key 'duration': expected a number"):
        sc.load(f)


def test_unknown_plant_parameter_and_missing_file(tmp_path):
    f = write(tmp_path, 'description = "x"\nduration = 1.0\n[plant]\nMass = 3.0\n')
    with pytest.raises(ConfigError, match=r"unknown key 'plant\.Mass'"):
        sc.load(f)
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        sc.load("nope")
    with pytest.raises(ConfigError, match="not found"):
        sc.load(tmp_path / "absent.toml")


def test_bad_random_spec(tmp_path):
    f = write(tmp_path, 'description = "x"\nduration = 1.0\n[[payload]]\nt = {uniform = [2, 1]}\n'
                        'mass = 5.0\n')
    with pytest.raises(ConfigError, match=r"payload\[0\]\.t.*lo <= hi"):
        sc.load(f)


def test_random_draws_follow_the_seed():
    a = sc.load_resolved("cog_change", seed=7).data["payload"]
    b = sc.load_resolved("cog_change", seed=7).data["payload"]
    c = sc.load_resolved("cog_change", seed=8).data["payload"]
    assert a == b
    assert a != c
    for p in a:
        assert 0.25 <= p["x"] <= 0.40 and 0.30 <= p["z"] <= 0.50


def test_overrides_are_validated():
    s = sc.load_resolved("push_150N", seed=0, overrides={"push.0.peak": 80.0, "duration": 3.0})
    assert s.data["push"][0]["peak"] == 80.0 and s.n_steps == 600
    with pytest.raises(ConfigError, match="no item '3'"):
        sc.load("push_150N", overrides={"push.3.peak": 1.0})


def test_push_profile_keeps_its_impulse():
    s = sc.load_resolved("push_150N", seed=0)
    p = sc.profiles(s)
    impulse = p.F_push.sum() * s.dt
    assert impulse == pytest.approx(150.0 * 0.3 * 2 / np.pi, rel=1e-3)


def test_payloads_combine_at_their_centroid(tmp_path):
    f = write(tmp_path, 'description = "x"\nduration = 1.0\n'
                        '[[payload]]\nt = 0.2\nmass = 5.0\nx = 0.2\nz = 0.4\n'
                        '[[payload]]\nt = 0.6\nmass = 5.0\nx = 0.4\nz = 0.2\n')
    p = sc.profiles(sc.resolve(sc.load(f), 0))
    assert p.payload_mass[0] == 0 and p.payload_mass[50] == 5 and p.payload_mass[150] == 10
    assert p.payload_x[150] == pytest.approx(0.3) and p.payload_z[150] == pytest.approx(0.3)


def test_release_and_remote_profiles():
    p = sc.profiles(sc.load_resolved("mode_switch", 0))
    assert p.support[0] and p.support[199] and not p.support[200]
    p = sc.profiles(sc.load_resolved("drive", 0))
    assert p.v_target.max() == pytest.approx(2.0) and p.v_target[-1] == pytest.approx(0.0)

"""Resolving a run fast (issue 22) gives what validating the whole scenario gives: the
same data, the same first error, an edited file seen, each run its own profiles."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from scorpio.config import copy_tree, load_toml
from scorpio.errors import ConfigError
from scorpio.pipeline.sim import scenario as S


def _whole(path: Path, overrides: dict) -> dict:
    """:func:`scenario.load` by its definition: the file, the overrides, one validation."""
    raw = load_toml(path)
    for key, value in overrides.items():
        S.set_dotted(raw, key, value, f"{path} (override)")
    return S.validate_dict(raw, str(path))


@pytest.mark.parametrize("overrides", [
    {},
    {"plant.M": 150.5},
    {"plant.M": 151.0, "duration": 3.0},
    {"duration": 3.0, "push.0.peak": 90.0, "plant.I_max": 35.0},
    {"plant": {"M": 120.0}},
])
def test_load_equals_validating_the_whole(overrides: dict) -> None:
    path = S.find("push_150N")
    for _ in range(2):  # the second from the cache
        data = S.load("push_150N", overrides)
        whole = _whole(path, overrides)
        assert data == whole and repr(data) == repr(whole)  # values and key order


def test_the_first_error_is_the_one_of_the_whole(tmp_path: Path) -> None:
    path = tmp_path / "two_heights.toml"
    path.write_text('description = "two heights"\nduration = 2.0\n'
                    '[[push]]\nt = 0.5\npeak = 10.0\nheight = 0.5\n'
                    '[[push]]\nt = 1.0\npeak = 10.0\nheight = 0.7\n')
    # an unphysical plant value and two push heights: the plant's error comes first
    with pytest.raises(ConfigError) as fast:
        S.load(path, {"plant.M": -1.0})
    with pytest.raises(ConfigError) as whole:
        _whole(path, {"plant.M": -1.0})
    assert str(fast.value) == str(whole.value) and "plant.M" in str(fast.value)
    with pytest.raises(ConfigError, match="one height"):
        S.load(path, {"plant.M": 150.0})


def test_an_edited_scenario_file_is_seen(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('description = "mine"\nduration = 2.0\n')
    assert S.load_resolved(path, 0, {"plant.M": 150.0}).duration == 2.0
    # the same size, changed within the same clock tick
    path.write_text('description = "mine"\nduration = 3.0\n')
    assert S.load_resolved(path, 0, {"plant.M": 150.0}).duration == 3.0


def test_each_run_gets_its_own_profiles() -> None:
    sc = S.load_resolved("push_loaded", 0, {"duration": 3.0})
    a, b = S.profiles(sc), S.profiles(sc)
    ref = S._sample(sc)
    for name in ("F_push", "payload_mass", "payload_x", "payload_z", "support",
                 "v_target", "yaw_rate_target"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x, getattr(ref, name)) and x.dtype == getattr(ref, name).dtype
        assert not np.shares_memory(x, y)
    a.F_push[:] = 1.0
    a.events[0]["t"] = -1.0
    c = S.profiles(sc)
    assert np.array_equal(c.F_push, ref.F_push) and c.events == ref.events


def test_random_values_are_drawn_as_before() -> None:
    data = S.load("push_150N", {"push.0.peak": {"uniform": [100.0, 200.0]}})
    # the stream: PCG64 seeded with [seed, 1], its first draw for the first random value
    expected = float(np.random.Generator(np.random.PCG64([5, 1])).uniform(100.0, 200.0))
    assert S.resolve(data, 5).data["push"][0]["peak"] == expected
    assert S.resolve(data, 5).data == S.resolve(copy.deepcopy(data), 5).data


def test_shipped_scenarios_are_listed_as_the_glob_lists_them() -> None:
    glob = {p.stem: p for p in sorted(S.SCENARIO_DIR.glob("*.toml"))}
    assert S.available() == glob and list(S.available()) == list(glob)
    with pytest.raises(ConfigError, match="unknown scenario 'no_such'"):
        S.find("no_such")


def test_copy_tree_is_a_deep_copy_of_a_configuration_tree() -> None:
    tree = load_toml(S.find("push_loaded"))
    c = copy_tree(tree)
    assert c == copy.deepcopy(tree)
    c["push"][0]["peak"] = -1.0
    assert tree["push"][0]["peak"] != -1.0

"""Config loading: every bad value is a clear error naming the key."""

import pytest

from uuv_core.config import CONFIG_DIR, ConfigError, KeyPathError, Section, lookup_key, replace_key, split_key
from uuv_core.falcon import FalconParameters


def _write(tmp_path, text):
    path = tmp_path / "falcon.toml"
    path.write_text(text)
    return path


def _falcon_text():
    return (CONFIG_DIR / "falcon.toml").read_text()


def test_shipped_config_loads():
    params = FalconParameters.load()
    assert params.mass == 60.0


def test_missing_key_is_named(tmp_path):
    text = _falcon_text().replace("mass = 60.0", "")
    with pytest.raises(ConfigError, match=r"falcon.toml: vehicle.mass: missing"):
        FalconParameters.from_config(Section.load(_write(tmp_path, text)))


def test_negative_mass_is_named(tmp_path):
    text = _falcon_text().replace("mass = 60.0", "mass = -60.0")
    with pytest.raises(ConfigError, match=r"vehicle.mass: must be > 0.0, got -60.0"):
        FalconParameters.from_config(Section.load(_write(tmp_path, text)))


@pytest.mark.parametrize("literal", ["nan", "inf", "-inf"])
def test_non_finite_is_named(tmp_path, literal):
    text = _falcon_text().replace("I_z = 6.8", f"I_z = {literal}")
    with pytest.raises(ConfigError, match=r"vehicle.I_z: must be finite"):
        FalconParameters.from_config(Section.load(_write(tmp_path, text)))


def test_wrong_vector_length_and_type(tmp_path):
    text = _falcon_text().replace("linear = [26.73, 26.62, 21.02, 4.266]", "linear = [26.73, 26.62]")
    with pytest.raises(ConfigError, match=r"damping.linear: must be a list of 4 numbers"):
        FalconParameters.from_config(Section.load(_write(tmp_path, text)))
    text = _falcon_text().replace("alpha_deg = 30.76", 'alpha_deg = "thirty"')
    with pytest.raises(ConfigError, match=r"thrusters.alpha_deg: must be a number"):
        FalconParameters.from_config(Section.load(_write(tmp_path, text)))


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        Section.load(_write(tmp_path, "[vehicle\nmass = 1"))
    with pytest.raises(ConfigError, match="config file not found"):
        Section.load(tmp_path / "nope.toml")


def test_choices_and_bounds():
    section = Section.from_dict({"controller": "pid", "n": 3}, "autopilot.toml")
    with pytest.raises(ConfigError, match=r"autopilot.toml: controller: must be one of fbstt, bstt, mpc, got 'pid'"):
        section.string("controller", choices=("fbstt", "bstt", "mpc"))
    with pytest.raises(ConfigError, match=r"n: must be >= 20, got 3"):
        section.integer("n", ge=20)


# -- the dotted-key walker ------------------------------------------------------
def test_split_key():
    assert split_key("sliding_mode.K1") == [("sliding_mode", None), ("K1", None)]
    assert split_key("fuzzy.v_m[2]") == [("fuzzy", None), ("v_m", 2)]
    for bad in ("fuzzy..v_m", "fuzzy.v_m[x]", "fuzzy.2a", ""):
        with pytest.raises(ValueError, match="bad component"):
            split_key(bad)


def test_lookup_key_says_how_far_it_got():
    data = {"a": {"b": 1.0, "v": [1, {"w": 2}]}}
    assert lookup_key(data, ["a", "b"]) == 1.0
    assert lookup_key(data, split_key("a.v[1].w")) == 2
    assert lookup_key(data, []) is data
    for parts, depth, node in ((["a", "c"], 1, data["a"]), (["x"], 0, data), (["a", "b", "c"], 2, 1.0),
                               (split_key("a.v[2]"), 1, [1, {"w": 2}]), (split_key("a.b[0]"), 1, 1.0)):
        with pytest.raises(KeyPathError) as info:
            lookup_key(data, parts)
        assert (info.value.depth, info.value.node) == (depth, node), parts
        assert isinstance(info.value, KeyError)


def test_replace_key_copies_the_path_only():
    data = {"a": {"b": 1.0, "v": [1, 2]}, "other": {"x": 1}}
    out = replace_key(data, ["a", "b"], 5.0)
    assert out == {"a": {"b": 5.0, "v": [1, 2]}, "other": {"x": 1}}
    assert data["a"]["b"] == 1.0 and out["other"] is data["other"]
    out = replace_key(data, split_key("a.v[1]"), 7)
    assert out["a"]["v"] == [1, 7] and data["a"]["v"] == [1, 2]
    with pytest.raises(KeyPathError):
        replace_key(data, ["a", "c"], 1.0)

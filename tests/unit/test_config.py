"""Config loading: every bad value is a clear error naming the key."""

import pytest

from uuv_core.config import CONFIG_DIR, ConfigError, Section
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

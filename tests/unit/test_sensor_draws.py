"""The sensors' float path draws the numbers numpy's calls draw: a noise
model's ``draw`` equals its ``sample`` from the same generator state, exactly,
and keeps the generator where ``sample`` leaves it."""
import numpy as np
import pytest

from sim_vehicle.sensors import GaussianNoise, NoNoise, RangeGaussianNoise, UniformNoise

MODELS = [UniformNoise(0.1), UniformNoise(0.0), GaussianNoise(0.02), GaussianNoise(0.0), NoNoise(),
          RangeGaussianNoise(0.05, 0.005, (0.0, 0.0, 0.0))]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: f"{m.name}")
@pytest.mark.parametrize("size", [1, 2, 3])
def test_draw_is_sample_as_floats(model, size):
    a, b = np.random.default_rng(2023), np.random.default_rng(2023)
    for _ in range(200):
        drawn = model.draw(a, size)
        assert all(type(x) is float for x in drawn)
        assert drawn == model.sample(b, size).tolist()
    assert a.random() == b.random()


@pytest.mark.parametrize("model", MODELS, ids=lambda m: f"{m.name}")
@pytest.mark.parametrize("size", [1, 2, 3])
def test_add_is_value_plus_draw(model, size):
    """``add`` gives x + n with n the numbers ``draw`` gives, bit for bit
    (including -0.0 + 0.0), and leaves the generator where ``draw`` does."""
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    value = [-0.0, 1.25, -3.5][:size]
    for _ in range(200):
        noisy = model.add(a, value)
        expected = [x + n for x, n in zip(value, model.draw(b, size))]
        assert all(type(x) is float for x in noisy)
        assert [x.hex() for x in noisy] == [x.hex() for x in expected]
    assert a.random() == b.random()

import numpy as np
import pytest
import torch

from herkit.agents.normalizer import InputNormalizer, Normalizer


def test_normalizer_matches_numpy():
    rng = np.random.default_rng(0)
    x1, x2 = rng.normal(3, 2, (500, 4)), rng.normal(-1, 0.5, (300, 4))
    n = Normalizer(4, eps=0.01, clip=100.0)
    n.update(x1)
    n.update(x2)
    data = np.concatenate([x1, x2])
    assert np.allclose(n.mean, data.mean(0), atol=1e-5)
    assert np.allclose(n.std, data.std(0), rtol=1e-4)
    assert np.allclose(n.normalize(data[:5]), (data[:5] - data.mean(0)) / data.std(0), atol=1e-4)


def test_std_floor_and_clip():
    n = Normalizer(2, eps=0.01, clip=5.0)
    assert np.array_equal(n.mean, [0, 0]) and np.array_equal(n.std, [1, 1])  # before any data
    n.update(np.ones((10, 2)))
    assert np.allclose(n.std, 0.01)  # zero variance -> eps
    assert np.array_equal(n.normalize(np.array([[2.0, 0.0]])), [[5.0, -5.0]])  # clipped


def test_input_normalizer_clips_raw_values_first():
    n = InputNormalizer(1, 1, clip_obs=200.0, eps=0.01, clip_norm=1e9)
    n.update(np.array([[1e6], [0.0]]), np.array([[0.0], [0.0]]))
    assert n.obs.mean[0] == pytest.approx(100.0)  # 1e6 clipped to 200
    out = n(np.array([[1e6]]), np.array([[0.0]]))
    assert out.shape == (1, 2) and out[0, 0] == pytest.approx(1.0)


def test_input_normalizer_clips_raw_goals_too():
    n = InputNormalizer(1, 1, clip_obs=200.0, eps=0.01, clip_norm=1e9)
    n.update(np.array([[0.0], [0.0]]), np.array([[-1e6], [0.0]]))
    assert n.goal.mean[0] == pytest.approx(-100.0)  # -1e6 clipped to -200
    out = n(np.array([[0.0]]), np.array([[-1e6]]))
    assert out[0, 1] == pytest.approx((-200.0 + 100.0) / 100.0)  # clipped before normalising: -1


def test_state_round_trip_is_tensors():
    n = InputNormalizer(3, 2, 200.0, 0.01, 5.0)
    n.update(np.random.default_rng(1).normal(size=(50, 3)), np.random.default_rng(2).normal(size=(50, 2)))
    state = n.state_dict()
    assert isinstance(state["obs"]["sum"], torch.Tensor)
    m = InputNormalizer(3, 2, 200.0, 0.01, 5.0)
    m.load_state_dict(state)
    x, g = np.ones((4, 3)), np.ones((4, 2))
    assert np.array_equal(m(x, g), n(x, g))

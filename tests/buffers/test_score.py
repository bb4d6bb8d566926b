"""TrajectoryScore (Eq. 6) against hand computations."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from wnepo.buffers import TrajectoryScore
from wnepo.buffers import score as score_module


def trajectory(rewards, shape_t1: bool = True) -> TensorDict:
    reward = torch.tensor(rewards, dtype=torch.float32)
    return TensorDict({("next", "reward"): reward.unsqueeze(-1) if shape_t1 else reward}, [len(rewards)])


def test_matches_hand_computation():
    # r = [1, -2, 3, 0.5], gamma = 0.9
    # R = 1 + 0.9 * -2 + 0.81 * 3 + 0.729 * 0.5 = 1.9945
    # mean = 0.625; var = (0.375^2 + 2.625^2 + 2.375^2 + 0.125^2) / 4 = 12.6875 / 4 = 3.171875
    # W = 0.4 * 1.9945 + 0.5 * 3.171875 + 0.1 * 4 = 2.7837375
    score = TrajectoryScore(alpha=(0.4, 0.5, 0.1), gamma=0.9)
    assert score(trajectory([1.0, -2.0, 3.0, 0.5])) == pytest.approx(2.7837375, abs=1e-12)


def test_each_term_alone():
    rewards = [2.0, 0.0, -1.0]
    assert TrajectoryScore(alpha=(1, 0, 0), gamma=0.5)(trajectory(rewards)) == pytest.approx(2.0 + 0.0 - 0.25)
    assert TrajectoryScore(alpha=(0, 1, 0))(trajectory(rewards)) == pytest.approx(14 / 9)  # population variance
    assert TrajectoryScore(alpha=(0, 0, 1))(trajectory(rewards)) == 3.0


def test_default_weights_are_the_papers():
    score = TrajectoryScore()
    assert score.alpha == (0.4, 0.5, 0.1) and score.gamma == 0.99
    assert score(trajectory([1.0])) == pytest.approx(0.4 * 1.0 + 0.5 * 0.0 + 0.1 * 1)


def test_gamma_edges_and_reward_shape():
    assert TrajectoryScore(alpha=(1, 0, 0), gamma=0.0)(trajectory([3.0, 5.0])) == 3.0
    assert TrajectoryScore(alpha=(1, 0, 0), gamma=1.0)(trajectory([3.0, 5.0], shape_t1=False)) == 8.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(-100, 100, width=32), min_size=1, max_size=12), min_size=1, max_size=6),
       st.floats(0, 1))
def test_vectorised_scores_equal_one_by_one(rewards, gamma):
    score = TrajectoryScore(alpha=(0.3, -0.7, 1.1), gamma=gamma)
    flat = torch.tensor([r for rs in rewards for r in rs]).unsqueeze(-1)
    lengths = [len(rs) for rs in rewards]
    together = score.segment_scores(flat, torch.tensor(lengths))
    one_by_one = torch.tensor([score(trajectory(rs)) for rs in rewards], dtype=torch.float64)
    torch.testing.assert_close(together, one_by_one, rtol=1e-12, atol=1e-9)
    from_pieces = torch.tensor(score.score_list(list(flat.split(lengths)), lengths), dtype=torch.float64)
    torch.testing.assert_close(from_pieces, together, rtol=1e-12, atol=1e-9)
    numpy_floats, score_module._NUMPY_FLOATS = score_module._NUMPY_FLOATS, ()  # the torch code
    try:
        torch.testing.assert_close(score.segment_scores(flat, torch.tensor(lengths)), together, rtol=1e-12, atol=1e-9)
    finally:
        score_module._NUMPY_FLOATS = numpy_floats
    for rs, value in zip(rewards, together.tolist(), strict=True):
        ret = sum(gamma**t * r for t, r in enumerate(rs))
        mean = sum(rs) / len(rs)
        var = sum((r - mean) ** 2 for r in rs) / len(rs)
        assert value == pytest.approx(0.3 * ret - 0.7 * var + 1.1 * len(rs), rel=1e-9, abs=1e-7)


@pytest.mark.parametrize("alpha", [(1.0, 2.0), (1, 2, 3, 4), "abc", (1, "x", 2), (1, math.nan, 0)])
def test_bad_alpha(alpha):
    with pytest.raises(ValueError, match="alpha"):
        TrajectoryScore(alpha=alpha)


@pytest.mark.parametrize("gamma", [-0.01, 1.01, math.nan])
def test_bad_gamma(gamma):
    with pytest.raises(ValueError, match="gamma"):
        TrajectoryScore(gamma=gamma)


def test_missing_reward_and_bad_shapes():
    with pytest.raises(ValueError, match="reward"):
        TrajectoryScore()(TensorDict({"x": torch.zeros(3)}, [3]))
    with pytest.raises(ValueError, match="one reward per step"):
        TrajectoryScore()(TensorDict({("next", "reward"): torch.zeros(3, 2)}, [3]))
    with pytest.raises(ValueError, match="batch size"):
        TrajectoryScore()(TensorDict({("next", "reward"): torch.zeros(0, 1)}, [0]))

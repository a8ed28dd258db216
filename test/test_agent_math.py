"""DreamerV3 math helpers against hand-computed values."""
import math

import pytest
import torch

from wm_monitor.agent.dreamer_math import (ReturnNormaliser, lambda_returns, make_bins, symexp,
                                           symlog, twohot, twohot_loss, twohot_mean)


def test_symlog_values_and_inverse():
    x = torch.tensor([-10.0, -1.0, 0.0, 1.0, math.e - 1.0])
    expected = torch.tensor([-math.log(11.0), -math.log(2.0), 0.0, math.log(2.0), 1.0])
    assert torch.allclose(symlog(x), expected, atol=1e-6)
    assert torch.allclose(symexp(symlog(x)), x, atol=1e-5)


def test_twohot_hand_computed():
    bins = torch.tensor([-1.0, 0.0, 1.0, 2.0])
    out = twohot(torch.tensor([0.25, 2.0, -5.0, 1.0, 7.0]), bins)
    expected = torch.tensor([
        [0.0, 0.75, 0.25, 0.0],  # 0.25 is a quarter of the way from bin 0 to bin 1
        [0.0, 0.0, 0.0, 1.0],    # exactly on the top bin
        [1.0, 0.0, 0.0, 0.0],    # below the range: all on the bottom bin
        [0.0, 0.0, 1.0, 0.0],    # exactly on an interior bin
        [0.0, 0.0, 0.0, 1.0],    # above the range
    ])
    assert torch.allclose(out, expected, atol=1e-6)
    assert torch.allclose(out.sum(-1), torch.ones(5))


def test_twohot_expectation_recovers_value_and_mean_decodes():
    bins = make_bins(255, -20.0, 20.0)
    values = torch.tensor([-3.3, 0.0, 0.01, 12.5])
    enc = twohot(symlog(values), bins)
    assert torch.allclose(symexp((enc * bins).sum(-1)), values, atol=1e-4)
    # logits = log(two-hot) decode back to the value; the loss is minimal for those logits
    logits = torch.log(enc.clamp_min(1e-12))
    assert torch.allclose(twohot_mean(logits, bins), values, atol=1e-3)
    loss_right = twohot_loss(logits, values, bins)
    loss_wrong = twohot_loss(logits, values + 5.0, bins)
    assert torch.all(loss_right < loss_wrong)


def test_make_bins_validation():
    with pytest.raises(ValueError, match="num_bins"):
        make_bins(1, -1.0, 1.0)
    with pytest.raises(ValueError, match="high > low"):
        make_bins(3, 1.0, 1.0)


def test_lambda_returns_hand_computed():
    # H = 2, gamma = 0.5, lambda = 0.5, continue = 1
    reward = torch.tensor([1.0, 2.0])
    cont = torch.tensor([1.0, 1.0])
    value = torch.tensor([0.0, 4.0, 8.0])
    # R_1 = r_2 + g * ((1 - l) v_2 + l v_2) = 2 + 0.5 * 8 = 6
    # R_0 = r_1 + g * ((1 - l) v_1 + l R_1) = 1 + 0.5 * (0.5 * 4 + 0.5 * 6) = 3.5
    out = lambda_returns(reward, cont, value, 0.5, 0.5)
    assert torch.allclose(out, torch.tensor([3.5, 6.0]))
    # a terminal transition cuts the bootstrap: R_1 = r_2 = 2, R_0 = 1 + 0.5 * (2 + 1) = 2.5
    out = lambda_returns(reward, torch.tensor([1.0, 0.0]), value, 0.5, 0.5)
    assert torch.allclose(out, torch.tensor([2.5, 2.0]))
    with pytest.raises(ValueError, match="one more step"):
        lambda_returns(reward, cont, value[:2], 0.5, 0.5)


def test_return_normaliser_percentiles_ema_and_floor():
    norm = ReturnNormaliser(decay=0.5, low_percentile=0.0, high_percentile=100.0, limit=1.0)
    assert norm.update(torch.tensor([0.0, 10.0])) == pytest.approx(10.0)  # first batch taken as is
    # EMA: low 0.5 * 0 + 0.5 * 2 = 1, high 0.5 * 10 + 0.5 * 4 = 7
    assert norm.update(torch.tensor([2.0, 4.0])) == pytest.approx(6.0)
    small = ReturnNormaliser(limit=1.0)
    assert small.update(torch.tensor([0.1, 0.2])) == 1.0  # small returns are not amplified
    restored = ReturnNormaliser(decay=0.5, low_percentile=0.0, high_percentile=100.0)
    restored.load_state_dict(norm.state_dict())
    assert restored.scale == pytest.approx(norm.scale)

"""GAE with termination and truncation against a hand computation."""

from __future__ import annotations

import pytest
import torch

from asrl_cli.rl.gae import compute_gae

GAMMA, LAM = 0.9, 0.8  # gamma * lambda = 0.72


def _rollout() -> dict[str, torch.Tensor]:
    # (T=4, N=2). env 0: terminates at t=1, is truncated at t=2 (final obs value 10), then runs
    # on past the rollout end (next value 2). env 1: truncated at the last step t=3 (final obs
    # value 3); its next value 100 belongs to the reset obs of the next episode.
    return {
        "rewards": torch.tensor([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 1.0]]),
        "values": torch.tensor([[0.5, 1.0], [0.6, 1.0], [0.7, 1.0], [0.8, 1.0]]),
        "next_values": torch.tensor([2.0, 100.0]),
        "terminated": torch.tensor([[0, 0], [1, 0], [0, 0], [0, 0]], dtype=torch.bool),
        "truncated": torch.tensor([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=torch.bool),
        "final_values": torch.tensor([[0.0, 0.0], [0.0, 0.0], [10.0, 0.0], [0.0, 3.0]]),
    }


def test_gae_matches_hand_computation() -> None:
    adv, ret = compute_gae(**_rollout(), gamma=GAMMA, gae_lambda=LAM)

    # env 0, backwards:
    # t3: delta = 4 + 0.9*2.0 - 0.8 = 5.0                      (rollout-end bootstrap)
    # t2: delta = 3 + 0.9*10 - 0.7 = 11.3, no recursion        (truncation: final obs value)
    # t1: delta = 2 + 0 - 0.6 = 1.4, no recursion              (termination: no bootstrap)
    # t0: delta = 1 + 0.9*0.6 - 0.5 = 1.04; A = 1.04 + 0.72*1.4 = 2.048
    env0 = [2.048, 1.4, 11.3, 5.0]
    # env 1:
    # t3: delta = 1 + 0.9*3 - 1 = 2.7                          (final obs value, not 100)
    # t2: delta = 0 + 0.9*1 - 1 = -0.1; A = -0.1 + 0.72*2.7 = 1.844
    # t1: A = -0.1 + 0.72*1.844 = 1.22768
    # t0: A = -0.1 + 0.72*1.22768 = 0.7839296
    env1 = [0.7839296, 1.22768, 1.844, 2.7]
    expected = torch.tensor([env0, env1]).T
    assert adv.shape == (4, 2)
    assert torch.allclose(adv, expected, atol=1e-5)
    assert torch.allclose(ret, expected + _rollout()["values"], atol=1e-5)


def test_truncation_does_not_bootstrap_from_the_reset_observation() -> None:
    data = _rollout()
    adv, _ = compute_gae(**data, gamma=GAMMA, gae_lambda=LAM)
    data["final_values"] = torch.zeros(4, 2)  # what a "done = no bootstrap" trainer computes
    adv_zero, _ = compute_gae(**data, gamma=GAMMA, gae_lambda=LAM)
    assert adv[2, 0] - adv_zero[2, 0] == pytest.approx(0.9 * 10.0)
    assert adv[3, 1] - adv_zero[3, 1] == pytest.approx(0.9 * 3.0)
    # the termination at t=1 is unaffected by final values
    assert adv[1, 0] == pytest.approx(adv_zero[1, 0].item())


def test_termination_wins_when_both_flags_are_set() -> None:
    data = _rollout()
    data["truncated"] = data["truncated"].clone()
    data["truncated"][1, 0] = True
    data["final_values"][1, 0] = 50.0
    adv, _ = compute_gae(**data, gamma=GAMMA, gae_lambda=LAM)
    assert adv[1, 0] == pytest.approx(1.4)


def test_no_episode_end_is_plain_gae() -> None:
    rewards = torch.tensor([[1.0], [1.0]])
    values = torch.tensor([[0.0], [0.0]])
    zeros = torch.zeros(2, 1)
    adv, _ = compute_gae(rewards, values, torch.tensor([1.0]), zeros, zeros, zeros, GAMMA, LAM)
    # t1: 1 + 0.9*1 = 1.9; t0: 1 + 0 + 0.72*1.9 = 2.368
    assert torch.allclose(adv, torch.tensor([[2.368], [1.9]]))


def test_shape_mismatch_is_an_error() -> None:
    z = torch.zeros(3, 2)
    with pytest.raises(ValueError, match="shape mismatch"):
        compute_gae(z, torch.zeros(3, 3), torch.zeros(2), z, z, z, GAMMA, LAM)

import pytest
import torch

from herkit.agents import losses


def test_critic_target_twin_min_and_clip():
    reward = torch.tensor([-1.0, 0.0, -1.0, -1.0])
    next_q = torch.tensor([[-3.0, -0.5, 2.0, -100.0], [-2.0, -1.5, 1.0, -60.0]])
    y = losses.critic_target(reward, next_q, gamma=0.98, clip_range=(-50.0, 0.0))
    # by hand: -1 + .98 * -3 = -3.94; 0 + .98 * -1.5 = -1.47; -1 + .98 * 1 = -0.02; -1 + .98*-100 -> clip -50
    assert torch.allclose(y, torch.tensor([-3.94, -1.47, -0.02, -50.0]))
    positive = losses.critic_target(torch.tensor([0.0]), torch.tensor([[5.0]]), 0.98, (-50.0, 0.0))
    assert positive.item() == 0.0  # clipped at 0: no return above the best possible


def test_ddpg_target_single_critic_no_clip():
    y = losses.critic_target(torch.tensor([-1.0, 0.0]), torch.tensor([[-2.0, 3.0]]), 0.9, None)
    assert torch.allclose(y, torch.tensor([-1.0 - 1.8, 2.7]))


def test_smoothed_target_action_against_hand_computed_noise():
    action = torch.tensor([[0.0, 0.9, -0.95, 0.3]])
    g = torch.Generator().manual_seed(7)
    noise = torch.randn(action.shape, generator=torch.Generator().manual_seed(7))
    expected = (action + (noise * 0.2).clamp(-0.5, 0.5)).clamp(-1, 1)
    out = losses.smoothed_target_action(action, 0.2, 0.5, 1.0, g)
    assert torch.allclose(out, expected)
    # large noise is clipped at 0.5 before adding; the result at the action bounds
    big = losses.smoothed_target_action(torch.zeros(1000, 4), 10.0, 0.5, 1.0, torch.Generator().manual_seed(1))
    assert big.abs().max().item() == pytest.approx(0.5)
    scaled = losses.smoothed_target_action(torch.zeros(1000, 4), 10.0, 0.5, 2.0, torch.Generator().manual_seed(1))
    assert scaled.abs().max().item() == pytest.approx(1.0)  # noise in units of max_action


def test_smoothing_noise_lands_only_on_the_masked_dimensions_with_the_same_draws():
    action = torch.full((500, 4), -0.1)  # e.g. a gripper's hold command in the last dimension
    everywhere = losses.smoothed_target_action(action, 0.2, 0.5, 1.0, torch.Generator().manual_seed(3))
    mask = torch.tensor([1.0, 1.0, 1.0, 0.0])
    arm_only = losses.smoothed_target_action(action, 0.2, 0.5, 1.0, torch.Generator().manual_seed(3), mask)
    assert torch.equal(arm_only[:, 3], action[:, 3])  # the unmasked dimension is the target actor's own
    assert torch.equal(arm_only[:, :3], everywhere[:, :3])  # the others get the same noise as without a mask
    assert (everywhere[:, 3] > 0).float().mean().item() == pytest.approx(0.31, abs=0.06)  # -0.1 turned opening


def test_ddpg_has_no_smoothing():
    action = torch.rand(5, 4)
    assert losses.smoothed_target_action(action, 0.0, 0.5, 1.0, None) is action


def test_critic_and_actor_loss_values():
    q = torch.tensor([[1.0, 2.0], [3.0, 0.0]])
    target = torch.tensor([0.0, 1.0])
    assert losses.critic_loss(q, target).item() == pytest.approx((1 + 1 + 9 + 1) / 4)
    q_pi = torch.tensor([-1.0, -3.0])
    action = torch.tensor([[0.5, 0.0], [1.0, -1.0]])
    # -mean(q) = 2; l2 = mean(.25, 0, 1, 1) = .5625
    assert losses.actor_loss(q_pi, action, 1.0, 1.0).item() == pytest.approx(2.5625)
    assert losses.actor_loss(q_pi, 2 * action, 2.0, 0.5).item() == pytest.approx(2 + 0.5 * 0.5625)

import numpy as np
import pytest
import torch

from herkit import losses
from herkit.config import make_config, resolve
from herkit.envs import EnvSpec
from herkit.learner import Learner, TensorBatch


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


SPEC = EnvSpec("Toy-v0", 3, 2, 2, 1.0, 10)


def make_learner(algo, **kw):
    cfg = resolve(make_config({"algo": algo, "hidden_size": 16, **kw}), SPEC.horizon)
    return Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0)


def batch(n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorBatch(
        torch.randn(n, 5, generator=g),
        torch.randn(n, 5, generator=g),
        torch.rand(n, 2, generator=g) * 2 - 1,
        -torch.randint(0, 2, (n,), generator=g).float(),
    )


def test_td3_learner_updates_actor_every_second_step_ddpg_every_step():
    td3, ddpg = make_learner("td3"), make_learner("ddpg")
    assert td3.critic.n == 2 and ddpg.critic.n == 1
    td3_actor = [("loss/actor" in td3.update(batch(seed=i))) for i in range(4)]
    ddpg_actor = [("loss/actor" in ddpg.update(batch(seed=i))) for i in range(4)]
    assert td3_actor == [False, True, False, True] and ddpg_actor == [True] * 4


def test_learner_target_matches_losses_by_hand():
    """The learner's critic step uses exactly the target from the pure functions (DDPG: no noise)."""
    ln = make_learner("ddpg")
    b = batch()
    with torch.no_grad():
        next_q = ln.critic_target(b.next_inputs, ln.actor_target(b.next_inputs))
        y = (b.reward + 0.9 * next_q[0]).clamp(-10.0, 0.0)
        q = ln.critic(b.inputs, b.action)
        expected = ((q[0] - y) ** 2).mean()
    metrics = ln.update(b)
    assert metrics["loss/critic"].item() == pytest.approx(expected.item(), rel=1e-5)


def test_polyak_target_update():
    ln = make_learner("td3", polyak=0.75)
    before = [p.clone() for p in ln.critic_target.parameters()]
    for _ in range(2):
        ln.update(batch())
    assert all(torch.equal(a, b) for a, b in zip(before, ln.critic_target.parameters()))  # cycle mode: untouched
    online = [p.clone() for p in ln.critic.parameters()]
    ln.update_targets()
    for b0, on, new in zip(before, online, ln.critic_target.parameters()):
        assert torch.allclose(new, 0.75 * b0 + 0.25 * on, atol=1e-6)


def test_actor_step_target_update_mode():
    ln = make_learner("td3", target_update="actor_step")
    before = [p.clone() for p in ln.actor_target.parameters()]
    ln.update(batch())
    assert all(torch.equal(a, b) for a, b in zip(before, ln.actor_target.parameters()))
    ln.update(batch())  # actor step -> target step
    assert not all(torch.equal(a, b) for a, b in zip(before, ln.actor_target.parameters()))


def test_twin_critics_are_independent_networks():
    ln = make_learner("td3")
    q = ln.critic(batch().inputs, batch().action)
    assert q.shape == (2, 32) and not torch.allclose(q[0], q[1])


def test_bf16_precision_runs_and_keeps_fp32_weights():
    ln = make_learner("td3", precision="bf16")
    m = ln.update(batch())
    assert np.isfinite(m["loss/critic"].item())
    assert all(p.dtype == torch.float32 for p in ln.critic.parameters())

"""herkit.mlp's fused CPU kernels against plain PyTorch autograd (and autocast in bf16)."""

import pytest
import torch

from herkit import mlp
from herkit.config import make_config, resolve
from herkit.envs import EnvSpec
from herkit.learner import Learner, TensorBatch
from herkit.networks import Actor, Critics

pytestmark = pytest.mark.skipif(not mlp.available(), reason="this PyTorch build has no oneDNN fused linear")

SPEC = EnvSpec("Toy-v0", obs_dim=9, goal_dim=3, action_dim=4, max_action=2.0, horizon=10)


def inputs(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 12, generator=g)
    action = (torch.rand(n, 4, generator=g) * 4 - 2).requires_grad_(True)
    return obs, action


def grads(module, *tensors):
    return [p.grad.clone() for p in module.parameters()] + [t.grad.clone() for t in tensors]


def test_critics_fp32_fused_equals_autograd_outputs_and_gradients():
    torch.manual_seed(0)
    critics = Critics(12, 4, 32, 3, 2.0, n=2)
    obs, action = inputs()
    weight = torch.randn(2, 64)  # a loss that weights members and rows differently

    q_ref = critics(obs, action)
    (q_ref * weight).sum().backward()
    ref = grads(critics, action)
    critics.zero_grad(), action.grad.zero_()
    q = critics(obs, action, fused=torch.float32)
    (q * weight).sum().backward()

    assert q.shape == (2, 64)
    torch.testing.assert_close(q, q_ref, rtol=1e-5, atol=1e-6)
    for got, want in zip(grads(critics, action), ref, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)


def test_actor_fp32_fused_equals_autograd():
    torch.manual_seed(1)
    actor = Actor(12, 4, 32, 2, max_action=2.0)
    obs = torch.randn(50, 12, requires_grad=True)
    out_ref = actor(obs)
    out_ref.square().sum().backward()
    ref = grads(actor, obs)
    actor.zero_grad(), obs.grad.zero_()
    out = actor(obs, torch.float32)
    out.square().sum().backward()
    torch.testing.assert_close(out, out_ref, rtol=1e-5, atol=1e-6)
    for got, want in zip(grads(actor, obs), ref, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    assert all(p.grad.shape == p.shape and p.grad.dtype == torch.float32 for p in actor.parameters())


def test_bf16_fused_matches_autocast_and_returns_fp32_gradients():
    torch.manual_seed(2)
    critics = Critics(12, 4, 64, 3, 2.0, n=2)
    obs, action = inputs(256)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q_ref = critics(obs, action).float()
    q_ref.sum().backward()
    ref = grads(critics, action)
    critics.zero_grad(), action.grad.zero_()
    q = critics(obs, action, fused=torch.bfloat16)
    assert q.dtype == torch.bfloat16
    q.float().sum().backward()
    torch.testing.assert_close(q.float(), q_ref, rtol=1e-2, atol=1e-2)
    for got, want in zip(grads(critics, action), ref, strict=True):
        assert got.dtype == torch.float32
        torch.testing.assert_close(got, want, rtol=2e-2, atol=2e-2 * want.abs().max().item())


def test_one_member_of_a_frozen_critic_gives_input_gradients_only():
    torch.manual_seed(3)
    critics = Critics(12, 4, 32, 2, 2.0, n=2).requires_grad_(False)
    obs, action = inputs()
    q1 = critics.q1(obs, action, fused=torch.float32)
    torch.testing.assert_close(q1, critics.q1(obs, action))
    q1.sum().backward()
    assert all(p.grad is None for p in critics.parameters())
    ref_action = action.detach().clone().requires_grad_(True)
    critics.q1(obs, ref_action).sum().backward()
    torch.testing.assert_close(action.grad, ref_action.grad, rtol=1e-4, atol=1e-6)


def test_no_grad_forward_saves_nothing_and_matches():
    critics = Critics(12, 4, 32, 2, 2.0, n=2)
    obs, action = inputs()
    with torch.no_grad():
        q = critics(obs, action.detach(), fused=torch.float32)
    assert q.grad_fn is None
    torch.testing.assert_close(q, critics(obs, action).detach(), rtol=1e-5, atol=1e-6)


def random_batch(n=256, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorBatch(
        torch.randn(n, 12, generator=g),
        torch.randn(n, 12, generator=g),
        torch.rand(n, 4, generator=g) * 4 - 2,
        -torch.randint(0, 2, (n,), generator=g).float(),
    )


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_bf16_learner_fused_tracks_autocast_learner(algo):
    learners = []
    for fused in (True, False):
        cfg = resolve(make_config({"algo": algo, "hidden_size": 64, "precision": "bf16", "fused_mlp": fused}), 10)
        learners.append(Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0))
    assert learners[0]._fused == torch.bfloat16 and learners[1]._fused is None
    for step in range(6):
        metrics = [ln.update(random_batch(seed=step)) for ln in learners]
        assert metrics[0].keys() == metrics[1].keys()
        for key in metrics[0]:
            torch.testing.assert_close(metrics[0][key], metrics[1][key], rtol=2e-2, atol=2e-3)
    initial = Learner(SPEC, learners[0].config, torch.device("cpu"), seed=0).actor
    for a, b, a0 in zip(learners[0].actor.parameters(), learners[1].actor.parameters(), initial.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-2, atol=1e-3)
        assert (a - a0).abs().max() > 1e-3  # both moved, and moved alike


def test_fp32_learner_and_missing_kernels_use_plain_modules(monkeypatch):
    cfg = resolve(make_config({"precision": "fp32"}), 10)
    assert Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0)._fused is None
    cfg = resolve(make_config({"precision": "bf16"}), 10)
    assert Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0)._fused is None  # opt-in
    monkeypatch.setattr(mlp, "_linear_pointwise", None)
    cfg = resolve(make_config({"precision": "bf16", "fused_mlp": True}), 10)
    ln = Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0)
    assert ln._fused is None  # falls back to autocast
    assert torch.isfinite(ln.update(random_batch())["loss/critic"])

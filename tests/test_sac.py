"""SAC and TQC: the pure losses against numbers computed by hand, and the learners' wiring through
their public step (known weights, a known batch), each test first checking that the plausible wrong
wirings would give other numbers."""

import copy
import math

import numpy as np
import pytest
import torch

from herkit.agents import losses
from herkit.agents.base import TensorBatch, make_learner
from herkit.agents.normalizer import InputNormalizer
from herkit.agents.policy import Policy
from herkit.agents.sac import SoftLearner
from herkit.core.config import make_config, resolve
from herkit.core.spec import EnvSpec
from tests.test_learner import CLIP, batch

# max_action 2: a missing scaling by max_action shows; gamma 0.9, targets clipped to CLIP when asked.
SPEC = EnvSpec("Toy-v0", obs_dim=3, goal_dim=2, action_dim=2, max_action=2.0, horizon=10)


def make(algo="sac", workers=1, **kw):
    settings = {"algo": algo, "hidden_size": 16, "n_quantiles": 5, "clip_return": True, **kw}
    cfg = resolve(make_config(settings), SPEC.horizon)
    demos = cfg.demos if cfg.demos.dataset else None
    learner = make_learner(SPEC, cfg.agent, torch.device("cpu"), seed=0, demos=demos, workers=workers)
    assert isinstance(learner, SoftLearner)
    return learner


# ------------------------------------------------------------------------ pure functions
def test_squashed_gaussian_log_density_is_the_tanh_change_of_variables():
    mean = torch.tensor([[0.3, -1.0], [2.0, 0.0]])
    log_std = torch.tensor([[-1.0, 0.5], [0.0, -3.0]])
    noise = torch.tensor([[0.5, -2.0], [1.5, 0.1]])
    action, log_prob = losses.squashed_gaussian(mean, log_std, noise)
    u = mean + log_std.exp() * noise
    by_hand = torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)
    torch.testing.assert_close(action, torch.tanh(u))
    torch.testing.assert_close(log_prob, by_hand.sum(-1), rtol=1e-5, atol=1e-5)
    # far in the tail, where 1 - tanh(u)^2 underflows, the density stays finite
    _, tail = losses.squashed_gaussian(torch.tensor([[30.0]]), torch.tensor([[0.0]]), torch.tensor([[0.0]]))
    assert math.isfinite(tail.item()) and tail.item() == pytest.approx(
        -0.5 * math.log(2 * math.pi) + 2 * 30 - 2 * math.log(2), rel=1e-4
    )


def test_soft_critic_target_by_hand():
    reward = torch.tensor([-1.0, 0.0, -1.0])
    next_value = torch.tensor([-2.0, -0.5, -30.0])
    log_prob = torch.tensor([1.0, -2.0, 0.0])
    y = losses.soft_critic_target(reward, next_value, log_prob, 0.5, 0.9, (-10.0, 0.0))
    # -1 + .9 (-2 - .5) = -3.25; 0 + .9 (-.5 + 1) = .45 -> clipped 0; -1 + .9 (-30) -> -10
    torch.testing.assert_close(y, torch.tensor([-3.25, 0.0, -10.0]))
    terminal = torch.tensor([1.0, 0.0, 0.0])
    y = losses.soft_critic_target(reward, next_value, log_prob, 0.5, 0.9, None, terminal)
    torch.testing.assert_close(y, torch.tensor([-1.0, 0.45, -28.0]))
    atoms = torch.tensor([[-2.0, -1.0], [0.0, 1.0], [-5.0, -4.0]])  # TQC: atoms per transition
    y = losses.soft_critic_target(reward, atoms, log_prob, 0.5, 0.9, None)
    torch.testing.assert_close(y, torch.tensor([[-3.25, -2.35], [0.9, 1.8], [-5.5, -4.6]]))


def test_temperature_loss_raises_alpha_when_entropy_is_below_its_target():
    log_alpha = torch.zeros((), requires_grad=True)
    log_prob = torch.tensor([1.0, 3.0])  # entropy -2 < target -1
    loss = losses.temperature_loss(log_alpha, log_prob, target_entropy=-1.0)
    assert loss.item() == pytest.approx(0.0)  # log alpha = 0
    loss.backward()
    assert log_alpha.grad.item() == pytest.approx(-(2.0 - 1.0))  # -mean(log pi + target): descent raises alpha


def test_truncated_quantiles_pool_sort_and_drop_the_largest_per_critic():
    q = torch.tensor([[[3.0, 1.0, 2.0]], [[0.0, 5.0, 4.0]]])  # 2 critics, 1 transition, 3 quantiles
    out = losses.truncated_quantiles(q, drop_per_critic=1)
    torch.testing.assert_close(out, torch.tensor([[0.0, 1.0, 2.0, 3.0]]))  # 6 pooled, the 2 largest dropped
    assert losses.truncated_quantiles(q, 0).shape == (1, 6)


def test_quantile_huber_loss_by_hand():
    quantiles = torch.tensor([[[0.0, 1.0]]])  # 1 critic, 1 transition, tau = 0.25, 0.75
    targets = torch.tensor([[0.5, 4.0]])
    loss = losses.quantile_huber_loss(quantiles, targets)
    # deltas: q0: 0.5 (w .25, h .125), 4 (w .25, h 3.5); q1: -0.5 (w .25, h .125), 3 (w .75, h 2.5)
    expected = (0.25 * 0.125 + 0.25 * 3.5 + 0.25 * 0.125 + 0.75 * 2.5) / 4
    assert loss.item() == pytest.approx(expected)
    # 2 critics x 2 transitions x 2 quantiles: each transition's quantiles meet only its own atoms
    two = torch.tensor([[[0.0, 1.0], [5.0, 6.0]], [[1.0, 2.0], [5.0, 5.0]]])
    atoms = torch.tensor([[0.5, 4.0], [5.0, 5.5]])
    by_hand = 0.0
    for c in range(2):
        for b in range(2):
            for m, tau in enumerate((0.25, 0.75)):
                for k in range(2):
                    d = (atoms[b, k] - two[c, b, m]).item()
                    huber = 0.5 * d * d if abs(d) <= 1 else abs(d) - 0.5
                    by_hand += abs(tau - (d < 0)) * huber
    assert losses.quantile_huber_loss(two, atoms).item() == pytest.approx(by_hand / 16)
    # the gradient pushes each quantile towards its fraction of the targets
    q = quantiles.clone().requires_grad_(True)
    losses.quantile_huber_loss(q, torch.tensor([[10.0, 10.0]])).backward()
    assert (q.grad < 0).all()  # both below every target: move up
    # by hand, -sum over atoms of weight * clamp(delta, -1, 1) / 4:
    # q0: .25 * .5 + .25 * 1; q1: .25 * -.5 + .75 * 1
    q = quantiles.clone().requires_grad_(True)
    losses.quantile_huber_loss(q, targets).backward()
    torch.testing.assert_close(q.grad, torch.tensor([[[-0.375 / 4, -0.625 / 4]]]))


@pytest.mark.parametrize("kappa, chunk", [(1.0, 128), (0.3, 128), (1.0, 5)])
def test_fused_quantile_huber_loss_matches_autograd_in_value_and_gradient(kappa, chunk, monkeypatch):
    monkeypatch.setattr(losses._QuantileHuber, "CHUNK", chunk)  # 5: 17 transitions in chunks of 5, 5, 5, 2
    g = torch.Generator().manual_seed(0)
    q = (3 * torch.randn(3, 17, 5, generator=g, dtype=torch.float64)).requires_grad_(True)
    targets = 3 * torch.randn(17, 9, generator=g, dtype=torch.float64)
    targets[0, 0] = q[0, 0, 0].item()  # a delta of exactly 0
    fused = losses.quantile_huber_loss(q, targets, kappa)
    (grad,) = torch.autograd.grad(fused, q)
    reference = losses.quantile_huber_loss_autograd(q, targets, kappa)
    (grad_reference,) = torch.autograd.grad(reference, q)
    torch.testing.assert_close(fused, reference)
    torch.testing.assert_close(grad, grad_reference)
    # the targets are constants: no gradient reaches them even when they carry one
    t = targets.clone().requires_grad_(True)
    losses.quantile_huber_loss(q, t, kappa).backward()
    assert t.grad is None


# ------------------------------------------------------------------------ learner wiring
def move_critic_targets(ln, b, scale=3.0, center=-4.0):
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in ln.critic_target.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
        ln.critic_target.head.weight.mul_(scale)
        q = ln.critic_target(b.next_inputs, torch.zeros(b.next_inputs.shape[0], 2))
        q = q if q.dim() == 2 else q.mean(dim=2)
        ln.critic_target.head.bias.add_(center - q.mean(dim=1).view(-1, 1, 1))


def draws(ln, *shapes):
    g = torch.Generator().set_state(ln.generator.get_state())
    return [torch.randn(s, generator=g) for s in shapes]


def sampled(actor, inputs, noise):
    """The learner's a ~ pi(inputs) with this noise: max_action tanh(u), and the log density in [-1, 1]."""
    mean, log_std = actor.distribution(inputs)
    action, log_prob = losses.squashed_gaussian(mean, log_std, noise)
    return SPEC.max_action * action, log_prob


def test_squash_correction_epsilon_is_sb3s_form_which_stops_at_log_epsilon_once_the_action_saturates():
    """SB3's log pi subtracts log(1 - a^2 + 1e-6) of the action: the exact form's value where the
    action is far from its bounds, and a term that stops at log 1e-6 (no gradient) once tanh rounds to 1."""
    mean = torch.tensor([[0.3, -1.0], [2.0, 0.0]])
    log_std = torch.tensor([[-1.0, 0.5], [0.0, -3.0]])
    noise = torch.tensor([[0.5, -2.0], [1.5, 0.1]])
    action, log_prob = losses.squashed_gaussian(mean, log_std, noise, epsilon=1e-6)
    u = mean + log_std.exp() * noise
    by_hand = torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)
    torch.testing.assert_close(action, torch.tanh(u))
    torch.testing.assert_close(log_prob, by_hand.sum(-1), rtol=1e-5, atol=1e-5)
    _, exact = losses.squashed_gaussian(mean, log_std, noise)
    torch.testing.assert_close(log_prob, exact, rtol=1e-3, atol=1e-3)  # 1e-6 next to 1 - a^2 >= 0.005
    saturated = torch.tensor([[30.0]], requires_grad=True)
    _, tail = losses.squashed_gaussian(saturated, torch.tensor([[0.0]]), torch.tensor([[0.0]]), epsilon=1e-6)
    assert tail.item() == pytest.approx(-0.5 * math.log(2 * math.pi) - math.log(1e-6), rel=1e-5)  # exact: 57.7
    tail.sum().backward()
    assert saturated.grad.item() == 0.0  # the exact form's gradient there: 2 tanh(u) = 2


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_the_learners_samples_use_the_squash_correction_it_is_given(algo):
    """--squash-correction epsilon reaches the learner's log pi (the critic's target, the actor's and
    the temperature's losses all take it from there); the default stays the exact form."""
    inputs = torch.randn(64, SPEC.obs_dim + SPEC.goal_dim)
    for correction, epsilon in (("exact", None), ("epsilon", 1e-6)):
        ln = make(algo, squash_correction=correction)
        head, d = ln.actor.net[-1], SPEC.action_dim
        head.weight.data.zero_()
        head.bias.data[:d], head.bias.data[d:] = 12.0, -3.0  # u ~ 12 +- 0.05: far past tanh's float32 saturation
        (noise,) = draws(ln, (64, SPEC.action_dim))
        action, log_prob = ln._sample(inputs)
        mean, log_std = ln.actor.distribution(inputs)
        want_action, want = losses.squashed_gaussian(mean, log_std, noise, epsilon)
        torch.testing.assert_close(action, SPEC.max_action * want_action)
        torch.testing.assert_close(log_prob, want)
        # per dimension: the Gaussian's ~2.1, plus 13.8 (-log 1e-6) with epsilon, or 22.6 (2 (12 - log 2)) exact
        assert (log_prob.mean().item() < 40.0) == (correction == "epsilon")


def test_sac_critic_step_uses_target_critics_their_min_the_current_policy_and_the_entropy_term():
    ln = make("sac")
    b = batch()
    move_critic_targets(ln, b)
    (noise,) = draws(ln, (64, 2))
    alpha = ln.alpha

    def target(critic=ln.critic_target, reduce="min", entropy=True):
        with torch.no_grad():
            a, logp = sampled(ln.actor, b.next_inputs, noise)
            q = critic(b.next_inputs, a)
            v = q.min(dim=0).values if reduce == "min" else q[0]
            return (b.reward + 0.9 * (v - (alpha * logp if entropy else 0.0))).clamp(*CLIP)

    def loss(y):
        with torch.no_grad():
            return (ln.critic(b.inputs, b.action) - y).square().mean().item()

    expected = loss(target())
    for what, wrong in {"online critics": target(ln.critic), "Q1 alone": target(reduce="q1"),
                        "no entropy term": target(entropy=False)}.items():  # fmt: skip
        assert abs(loss(wrong) - expected) > 1e-3 * max(1.0, expected), what
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


def test_sac_actor_maximises_the_min_of_the_updated_critics_minus_alpha_log_pi_and_alpha_learns():
    ln = make("sac")
    actor0 = copy.deepcopy(ln.actor)
    log_alpha0 = ln.log_alpha.item()
    b = batch(seed=3)
    _, noise = draws(ln, (64, 2), (64, 2))  # the target's draw, then the actor step's
    alpha = ln.alpha
    metrics = ln.update(b)

    def actor_loss(reduce):
        with torch.no_grad():
            a, logp = sampled(actor0, b.inputs, noise)
            q = ln.critic(b.inputs, a)
            v = {"min": q.min(dim=0).values, "q1": q[0], "mean": q.mean(dim=0)}[reduce]
            return (alpha * logp - v).mean().item(), logp

    expected, logp = actor_loss("min")
    for reduce in ("q1", "mean"):
        assert abs(actor_loss(reduce)[0] - expected) > 1e-4, reduce
    assert metrics["loss/actor"].item() == pytest.approx(expected, rel=1e-5)
    # and the actor's gradient is that loss's, through the action and its log density (no detach)
    a, logp_graph = sampled(actor0, b.inputs, noise)
    loss_graph = (alpha * logp_graph - ln.critic(b.inputs, a).min(dim=0).values).mean()
    grads = torch.autograd.grad(loss_graph, list(actor0.parameters()))
    for p, g in zip(ln.actor.parameters(), grads):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)
    assert metrics["ent/entropy"].item() == pytest.approx(-logp.mean().item(), rel=1e-5)
    # metrics are detached: a metric holding the actor's graph would keep it alive until logged
    assert not any(m.requires_grad for m in metrics.values()), [k for k, m in metrics.items() if m.requires_grad]
    # one Adam step on -(log alpha (log pi + target entropy)): up when the entropy is below -|A| = -2
    below = -logp.mean().item() < -2.0
    assert ln.log_alpha.item() == pytest.approx(log_alpha0 + (1e-3 if below else -1e-3), abs=1e-6)
    # the target decides the direction: just above the policy's entropy alpha rises, just below it falls
    entropy = metrics["ent/entropy"].item()
    for offset, direction in ((0.3, 1.0), (-0.3, -1.0)):
        other = make("sac", target_entropy=entropy + offset)
        other.update(b)
        assert other.log_alpha.item() == pytest.approx(log_alpha0 + direction * 1e-3, abs=1e-6), offset


def test_fixed_entropy_coefficient_does_not_learn():
    ln = make("sac", ent_coef=0.1)
    ln.update(batch())
    ln.update(batch(seed=1))
    assert ln.alpha.item() == pytest.approx(0.1)


def test_tqc_critic_regresses_on_the_truncated_pooled_atoms_of_the_target_critics():
    ln = make("tqc", drop_quantiles=2)  # 2 critics x 5 quantiles, 4 dropped: 6 atoms
    b = batch(seed=4)
    move_critic_targets(ln, b)
    (noise,) = draws(ln, (64, 2))
    alpha = ln.alpha

    def atoms(critic=ln.critic_target, drop=2):
        with torch.no_grad():
            a, logp = sampled(ln.actor, b.next_inputs, noise)
            pooled = critic(b.next_inputs, a).permute(1, 0, 2).reshape(64, 10).sort(dim=-1).values[:, : 10 - 2 * drop]
            return (b.reward[:, None] + 0.9 * (pooled - alpha * logp[:, None])).clamp(*CLIP)

    def loss(y):
        with torch.no_grad():
            return losses.quantile_huber_loss(ln.critic(b.inputs, b.action), y).item()

    expected = loss(atoms())
    assert atoms().shape == (64, 6)
    for what, wrong in {"online critics": atoms(ln.critic), "no truncation": atoms(drop=0)}.items():
        assert abs(loss(wrong) - expected) > 1e-4 * max(1.0, expected), what
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_entropy_in_target_false_drops_the_bonus_from_the_critics_target_but_not_from_the_actors_loss(algo):
    """SAC-Lite (Yu et al. 2022): y = r + gamma V'(s'), while the actor still maximises Q + alpha H. Catches
    the setting ignored (the bonus kept), applied to the actor too, or alpha zeroed everywhere."""
    ln = make(algo, entropy_in_target=False, **({"drop_quantiles": 2} if algo == "tqc" else {}))
    b = batch(seed=5)
    move_critic_targets(ln, b)
    target_noise, actor_noise = draws(ln, (64, 2), (64, 2))
    alpha = ln.alpha
    assert alpha.item() > 0.5  # the bonus would be large: alpha starts at 1.0
    actor0 = copy.deepcopy(ln.actor)

    def target(entropy):
        with torch.no_grad():
            a, logp = sampled(ln.actor, b.next_inputs, target_noise)
            q = ln.critic_target(b.next_inputs, a)
            if algo == "sac":
                return (b.reward + 0.9 * (q.min(dim=0).values - (alpha * logp if entropy else 0.0))).clamp(*CLIP)
            pooled = q.permute(1, 0, 2).reshape(64, 10).sort(dim=-1).values[:, :6]
            return (b.reward[:, None] + 0.9 * (pooled - (alpha * logp[:, None] if entropy else 0.0))).clamp(*CLIP)

    def loss(y):
        with torch.no_grad():
            q = ln.critic(b.inputs, b.action)
            return losses.quantile_huber_loss(q, y).item() if algo == "tqc" else (q - y).square().mean().item()

    expected = loss(target(entropy=False))
    assert abs(loss(target(entropy=True)) - expected) > 1e-3 * max(1.0, expected)
    metrics = ln.update(b)
    assert metrics["loss/critic"].item() == pytest.approx(expected, rel=1e-5)
    with torch.no_grad():  # the actor's loss keeps alpha log pi, on the critics this update stepped
        a, logp = sampled(actor0, b.inputs, actor_noise)
        q = ln.critic(b.inputs, a)
        value = q.mean(dim=(0, 2)) if algo == "tqc" else q.min(dim=0).values
        with_bonus, without = (alpha * logp - value).mean().item(), (-value).mean().item()
    assert abs(with_bonus - without) > 1e-3
    assert metrics["loss/actor"].item() == pytest.approx(with_bonus, rel=1e-5)
    # and the temperature still takes its Adam step (lr 1e-3) on -(log alpha (log pi + target entropy))
    below = -logp.mean().item() < -2.0
    assert ln.log_alpha.item() == pytest.approx(math.log(alpha.item()) + (1e-3 if below else -1e-3), abs=1e-6)


def test_tqc_actor_maximises_the_mean_of_all_quantiles():
    ln = make("tqc")
    actor0 = copy.deepcopy(ln.actor)
    b = batch(seed=5)
    _, noise = draws(ln, (64, 2), (64, 2))
    alpha = ln.alpha
    metrics = ln.update(b)
    with torch.no_grad():
        a, logp = sampled(actor0, b.inputs, noise)
        q = ln.critic(b.inputs, a)
        expected = (alpha * logp - q.mean(dim=(0, 2))).mean().item()
        wrong = (alpha * logp - q.mean(dim=2).min(dim=0).values).mean().item()
    assert abs(wrong - expected) > 1e-4
    assert metrics["loss/actor"].item() == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_soft_bc_acts_on_the_deterministic_action_filtered_by_the_actors_value(algo):
    settings = {"dataset": "x", "demo_batch": 8, "batch_size": 16, "q_filter": True}
    ln = make(algo, workers=2, **settings)
    twin = make(algo, workers=2, **settings)
    with torch.no_grad():  # the second critic lower: min(Q1, Q2) and Q1 disagree, so the filter's choice shows
        for learner in (ln, twin):
            learner.critic.head.bias[1] -= 0.3
    b = batch(n=32, seed=6, n_demo=16)
    _, noise = draws(ln, (32, 2), (32, 2))
    alpha = ln.alpha
    metrics = ln.update(b)
    twin.critic.load_state_dict(ln.critic.state_dict())
    demo = b.is_demo
    with torch.no_grad():
        pi = twin.actor(b.inputs[demo])  # max_action tanh(mean)

        def value(x, a, reduce="right"):  # by hand: SAC the min of the critics, TQC the mean of all quantiles
            q = twin.critic(x, a)
            if reduce == "q1":  # TD3's filter
                return q[0].reshape(16, -1).mean(-1)
            if algo == "tqc":
                return q.mean(dim=(0, 2)) if reduce == "right" else q.mean(dim=2).min(dim=0).values
            return q.min(dim=0).values

        passes = value(b.inputs[demo], b.action[demo]) > value(b.inputs[demo], pi)
        for wrong in ("q1", "min of quantile means") if algo == "tqc" else ("q1",):
            assert not torch.equal(
                passes, value(b.inputs[demo], b.action[demo], wrong) > value(b.inputs[demo], pi, wrong)
            )
        per_row = (pi - b.action[demo]).square().sum(-1)
        a, logp = sampled(twin.actor, b.inputs, noise)
        rl = (alpha * logp - value(b.inputs, a)).mean().item()
    assert 0 < passes.sum() < 16
    bc = (per_row * passes).sum().item() / 2
    assert metrics["demo/bc_loss"].item() == pytest.approx(bc, rel=1e-5)
    assert metrics["demo/q_filter_pass"].item() == pytest.approx(passes.float().mean().item())
    assert metrics["loss/actor"].item() == pytest.approx(rl + bc, rel=1e-5)  # BC is in the step's loss
    assert not any(m.requires_grad for m in metrics.values())


def test_soft_learner_state_round_trip_continues_identically():
    a, b = make("tqc"), make("tqc")
    for i in range(3):
        a.update(batch(seed=i))
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    ma, mb = a.update(batch(seed=9)), b.update(batch(seed=9))
    assert all(torch.equal(ma[k], mb[k]) for k in ma)
    assert torch.equal(a.log_alpha, b.log_alpha)


def test_stochastic_policy_acts_on_its_mean_and_samples_from_rng():
    ln = make("sac")
    norm = InputNormalizer(3, 2, 200.0, 0.01, 5.0)
    policy = Policy(ln.actor, norm, SPEC, torch.device("cpu"))
    obs, goal = np.random.default_rng(0).normal(size=(6, 3)), np.random.default_rng(1).normal(size=(6, 2))
    with torch.no_grad():
        mean, log_std = ln.actor.distribution(torch.from_numpy(norm(obs, goal)))
    np.testing.assert_allclose(policy.act(obs, goal), SPEC.max_action * np.tanh(mean.numpy()), rtol=1e-6)
    a = policy.sample(obs, goal, np.random.default_rng(5))
    assert np.array_equal(a, policy.sample(obs, goal, np.random.default_rng(5)))  # reproducible
    noise = np.random.default_rng(5).standard_normal((6, 2))
    np.testing.assert_allclose(a, SPEC.max_action * np.tanh(mean.numpy() + np.exp(log_std.numpy()) * noise), rtol=1e-5)
    back = Policy.from_state_dict(policy.state_dict())
    np.testing.assert_array_equal(back.act(obs, goal), policy.act(obs, goal))  # the Gaussian actor survives saving
    td3 = Policy(make_learner(SPEC, resolve(make_config({"hidden_size": 16}), 10).agent, torch.device("cpu"), 0).actor,
                 norm, SPEC, torch.device("cpu"))  # fmt: skip
    with pytest.raises(TypeError, match="stochastic policy"):
        td3.sample(obs, goal, np.random.default_rng(0))


def test_terminal_transitions_are_not_bootstrapped_by_sac():
    ln = make("sac")
    b = batch(seed=8)
    terminal = (torch.arange(64) % 2 == 0).float()
    b = TensorBatch(b.inputs, b.next_inputs, b.action, b.reward, terminal=terminal)
    (noise,) = draws(ln, (64, 2))
    alpha = ln.alpha
    with torch.no_grad():
        a, logp = sampled(ln.actor, b.next_inputs, noise)
        v = ln.critic_target(b.next_inputs, a).min(dim=0).values
        y = (b.reward + 0.9 * (1 - terminal) * (v - alpha * logp)).clamp(*CLIP)
        expected = (ln.critic(b.inputs, b.action) - y).square().mean().item()
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


def test_tqc_terminal_atoms_are_the_reward_and_atoms_are_clipped_at_both_ends():
    ln = make("tqc")
    b = batch(seed=10)
    move_critic_targets(ln, b, scale=4.0, center=-2.0)
    terminal = (torch.arange(64) % 2 == 0).float()
    b = TensorBatch(b.inputs, b.next_inputs, b.action, b.reward, terminal=terminal)
    (noise,) = draws(ln, (64, 2))
    alpha = ln.alpha
    with torch.no_grad():
        a, logp = sampled(ln.actor, b.next_inputs, noise)
        pooled = ln.critic_target(b.next_inputs, a).permute(1, 0, 2).reshape(64, 10).sort(dim=-1).values[:, :6]
        raw = b.reward[:, None] + 0.9 * (1 - terminal[:, None]) * (pooled - alpha * logp[:, None])
        y = raw.clamp(*CLIP)
        assert (raw > 0).any() and (raw < -10).any()  # both ends of the clip are in play
        assert torch.equal(y[terminal > 0], b.reward[terminal > 0, None].expand(-1, 6))
        expected = losses.quantile_huber_loss(ln.critic(b.inputs, b.action), y).item()
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


def test_soft_learners_do_not_clip_targets_unless_asked():
    cfg = resolve(make_config({"algo": "sac"}), 50)
    assert cfg.agent.clip_return is False and cfg.agent.action_l2 == 0.0
    td3 = resolve(make_config({"algo": "td3"}), 50)
    assert td3.agent.clip_return is True and td3.agent.action_l2 == 1.0


@pytest.mark.parametrize("algo", ["td3", "sac", "tqc"])
def test_learners_refuse_a_config_with_auto_fields(algo):
    unresolved = make_config({"algo": algo}).agent  # n_critics etc. still auto
    with pytest.raises(ValueError, match="needs a resolved config"):
        make_learner(SPEC, unresolved, torch.device("cpu"), seed=0)


# ------------------------------------------------------------------------ settings that reach the learner
def test_soft_targets_move_by_polyak_after_each_cycle_or_each_actor_step():
    ln = make("sac")  # target_update cycle, polyak 0.95
    b = batch(seed=11)
    ln.update(b)
    online = [p.detach().clone() for p in ln.critic.parameters()]
    target = [p.detach().clone() for p in ln.critic_target.parameters()]
    assert any(not torch.equal(o, t) for o, t in zip(online, target))  # one critic step apart
    ln.update_targets()
    for p, o, t in zip(ln.critic_target.parameters(), online, target):
        torch.testing.assert_close(p, 0.95 * t + 0.05 * o)
    # actor_step: every actor step moves them by polyak (0.995 unless set); cycle: update() leaves them
    assert make("sac", target_update="actor_step").config.polyak == 0.995
    for mode, polyak, moves in (("actor_step", 0.8, 0.2), ("cycle", 0.8, 0.0)):
        ln = make("sac", target_update=mode, polyak=polyak)
        move_critic_targets(ln, b)  # targets far from the online critics, so a move shows
        target = [p.detach().clone() for p in ln.critic_target.parameters()]
        ln.update(b)
        for p, o, t in zip(ln.critic_target.parameters(), ln.critic.parameters(), target):
            torch.testing.assert_close(p, (1 - moves) * t + moves * o.detach(), msg=mode)


# A spec whose action dimension is neither its goal dimension nor a multiple of max_action's.
SPEC3 = EnvSpec("Toy3-v0", obs_dim=3, goal_dim=2, action_dim=3, max_action=2.0, horizon=10)


def test_temperature_starts_at_init_ent_coef_and_aims_at_minus_the_action_dimensions():
    cfg = resolve(make_config({"algo": "sac", "hidden_size": 16, "init_ent_coef": 0.3}), 10)
    ln = make_learner(SPEC3, cfg.agent, torch.device("cpu"), seed=0)
    assert ln.alpha.item() == pytest.approx(0.3)
    assert ln.target_entropy == -3.0  # -|A|: not -goal_dim, not scaled by max_action
    cfg = resolve(make_config({"algo": "tqc", "hidden_size": 16, "target_entropy": -1.5}), 10)
    assert make_learner(SPEC3, cfg.agent, torch.device("cpu"), seed=0).target_entropy == -1.5


def test_soft_actor_loss_adds_the_action_l2_penalty_on_the_scaled_action_when_set():
    ln = make("sac", action_l2=0.5)
    actor0 = copy.deepcopy(ln.actor)
    b = batch(seed=12)
    _, noise = draws(ln, (64, 2), (64, 2))
    alpha = ln.alpha
    metrics = ln.update(b)
    with torch.no_grad():
        a, logp = sampled(actor0, b.inputs, noise)
        rl = (alpha * logp - ln.critic(b.inputs, a).min(dim=0).values).mean().item()
        penalty = (a / SPEC.max_action).square().mean().item()
        unscaled = a.square().mean().item()
    assert abs(unscaled - penalty) > 1e-3
    assert metrics["loss/actor"].item() == pytest.approx(rl + 0.5 * penalty, rel=1e-5)


def test_gaussian_actor_clamps_log_std_to_sb3s_range():
    ln = make("sac")
    x = torch.randn(4, 5)
    with torch.no_grad():
        for bias, expected in ((100.0, 2.0), (-100.0, -20.0)):
            ln.actor.net[-1].bias[2:] = bias  # the log std half of the last layer
            ln.actor.net[-1].weight[2:] = 0.0
            _, log_std = ln.actor.distribution(x)
            assert torch.equal(log_std, torch.full_like(log_std, expected))

"""The learner's wiring, through its public step: known weights, a known batch, numbers computed by hand.

Each test spells out what one update must compute from the networks it is given, and checks
first that the plausible wrong wirings (online nets in the target, Q1 alone, no smoothing noise,
no clipping, the actor through min(Q1, Q2), an unfiltered or averaged BC loss) would give other
numbers, so that the comparison can tell them apart.
"""

import copy

import pytest
import torch

from herkit.agents.base import TensorBatch
from herkit.agents.td3 import DeterministicLearner as Learner
from herkit.core.config import ConfigError, make_config, resolve
from herkit.core.spec import EnvSpec
from tests.conftest import tensor_batch

SPEC = EnvSpec("Toy-v0", obs_dim=3, goal_dim=2, action_dim=2, max_action=1.0, horizon=10)  # gamma 0.9
CLIP = (-10.0, 0.0)  # [-1 / (1 - gamma), 0]


def make(algo="td3", workers=1, **kw):
    cfg = resolve(make_config({"algo": algo, "hidden_size": 16, **kw}), SPEC.horizon)
    demos = cfg.demos if cfg.demos.dataset else None
    return Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0, demos=demos, workers=workers)


def batch(n=64, seed=0, n_demo=0):
    return tensor_batch(n, seed, in_dim=5, action_dim=2, n_demo=n_demo)


def move_targets(ln, b, seed=1, head_scale=5.0, center=-4.0):
    """Give the target nets weights of their own (at the start they are copies of the online nets),
    and critic heads scaled and centred on ``b`` so that the twins' order varies from row to row
    and the targets fall outside [-10, 0] on both sides."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in [*ln.actor_target.parameters(), *ln.critic_target.parameters()]:
            p.add_(0.3 * torch.randn(p.shape, generator=g))
        head = ln.critic_target.head
        head.weight.mul_(head_scale)
        q = ln.critic_target(b.next_inputs, ln.actor_target(b.next_inputs))
        head.bias.add_(center - q.mean(dim=1).view(-1, 1, 1))


def smoothing_noise(ln, shape):
    """The noise the learner's generator will draw next (same generator state, same call)."""
    g = torch.Generator().set_state(ln.generator.get_state())
    return torch.randn(shape, generator=g)


def critic_targets(ln, b, noise, *, online=False, q1_only=False, clip=True):
    """y = clip(r + gamma * min_i Q'_i(s', clip(pi'(s') + clip(0.2 noise, -0.5, 0.5), -1, 1)))."""
    actor = ln.actor if online else ln.actor_target
    critic = ln.critic if online else ln.critic_target
    with torch.no_grad():
        a_next = (actor(b.next_inputs) + (0.2 * noise).clamp(-0.5, 0.5)).clamp(-1.0, 1.0)
        q_next = critic(b.next_inputs, a_next)
        q_next = q_next[0] if q1_only else q_next.min(dim=0).values
        y = b.reward + 0.9 * q_next
        return y.clamp(*CLIP) if clip else y


def critic_loss(ln, b, y):
    with torch.no_grad():
        return (ln.critic(b.inputs, b.action) - y).square().mean().item()


def test_td3_critic_step_uses_target_nets_twin_min_smoothing_and_clip():
    ln = make("td3")
    b = batch()
    move_targets(ln, b)
    noise = smoothing_noise(ln, (64, 2))
    y = critic_targets(ln, b, noise)
    expected = critic_loss(ln, b, y)
    wrong = {
        "online nets in the target": critic_targets(ln, b, noise, online=True),
        "Q1 alone in the target": critic_targets(ln, b, noise, q1_only=True),
        "no smoothing noise": critic_targets(ln, b, torch.zeros(64, 2)),
        "no clipping": critic_targets(ln, b, noise, clip=False),
    }
    assert (y == 0.0).any() and (y == -10.0).any()  # both ends of the clip are in play
    for what, y_wrong in wrong.items():  # the test can tell each of these apart
        assert abs(critic_loss(ln, b, y_wrong) - expected) > 1e-3 * max(1.0, expected), what
    metrics = ln.update(b)
    assert metrics["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


def test_target_noise_dims_keeps_the_smoothing_off_the_other_dimensions():
    ln = make("td3", target_noise_dims="1")
    b = batch(seed=6)
    move_targets(ln, b)
    noise = smoothing_noise(ln, (64, 2))
    noise[:, 0] = 0.0  # only dimension 1 is smoothed
    expected = critic_loss(ln, b, critic_targets(ln, b, noise))
    both = critic_loss(ln, b, critic_targets(ln, b, smoothing_noise(ln, (64, 2))))
    assert abs(both - expected) > 1e-3 * max(1.0, expected)  # the mask ignored would be told apart
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("dims, message", [("0,0", "distinct"), ("x", "distinct"), ("-1", "distinct"),
                                           ("2", "dimension 2, but the env's actions have 2")])  # fmt: skip
def test_target_noise_dims_rejects_what_it_cannot_apply(dims, message):
    with pytest.raises(ConfigError, match=message):
        make("td3", target_noise_dims=dims)


def test_ddpg_critic_step_uses_the_target_actor_and_critic():
    ln = make("ddpg")
    b = batch(seed=2)
    move_targets(ln, b, head_scale=1.0)
    zero = torch.zeros(64, 2)  # DDPG: no smoothing noise
    expected = critic_loss(ln, b, critic_targets(ln, b, zero))
    assert abs(critic_loss(ln, b, critic_targets(ln, b, zero, online=True)) - expected) > 1e-4
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


def actor_loss(critic, actor, b, which="q1", action_l2=1.0):
    with torch.no_grad():
        pi = actor(b.inputs)
        q = critic(b.inputs, pi)
        q_pi = {"q1": q[0], "q2": q[1], "min": q.min(dim=0).values}[which]
        return (-q_pi.mean() + action_l2 * pi.square().mean()).item()


def test_td3_actor_step_maximises_q1_of_the_updated_critic_with_the_action_penalty():
    ln = make("td3", policy_delay=1)
    actor_before = copy.deepcopy(ln.actor)
    b = batch(seed=3)
    metrics = ln.update(b)  # critic step, then the actor step against the updated critic
    expected = actor_loss(ln.critic, actor_before, b)
    for which in ("q2", "min"):
        assert abs(actor_loss(ln.critic, actor_before, b, which) - expected) > 1e-4, which
    assert metrics["loss/actor"].item() == pytest.approx(expected, rel=1e-5)
    # the actor took Adam's first step on that loss's gradient: lr * g / (|g| + eps)
    for after, before in zip(ln.actor.parameters(), actor_before.parameters()):
        g = after.grad
        torch.testing.assert_close(after - before, -1e-3 * g / (g.abs() + 1e-8), rtol=0, atol=1e-6)


def test_gradients_first_steps_the_actor_from_the_critic_before_the_critic_step():
    ln = make("td3", policy_delay=1, update_order="gradients_first")
    twin = make("td3", policy_delay=1)  # the same weights, the TD3 paper's order
    critic_before, actor_before = copy.deepcopy(ln.critic), copy.deepcopy(ln.actor)
    b = batch(seed=3)
    expected = actor_loss(critic_before, actor_before, b)
    mine, theirs = ln.update(b), twin.update(b)
    assert abs(theirs["loss/actor"].item() - expected) > 1e-4  # the two orders can be told apart
    assert mine["loss/actor"].item() == pytest.approx(expected, rel=1e-5)
    # the critic's step does not read the online actor: it is the same in either order
    assert mine["loss/critic"].item() == theirs["loss/critic"].item()
    assert all(torch.equal(a, c) for a, c in zip(ln.critic.parameters(), twin.critic.parameters()))
    for after, before in zip(ln.actor.parameters(), actor_before.parameters()):  # Adam's first step on that loss
        g = after.grad
        torch.testing.assert_close(after - before, -1e-3 * g / (g.abs() + 1e-8), rtol=0, atol=1e-6)


def test_gradients_first_moves_per_actor_step_targets_after_the_critic_step():
    ln = make("td3", policy_delay=1, update_order="gradients_first", target_update="actor_step", polyak=0.5)
    b = batch(seed=6)
    move_targets(ln, b)
    actor_target0, critic_target0 = copy.deepcopy(ln.actor_target), copy.deepcopy(ln.critic_target)
    noise = smoothing_noise(ln, (64, 2))
    expected = critic_loss(ln, b, critic_targets(ln, b, noise))
    early = copy.deepcopy(ln)  # the wrong order: the actor's step, its targets moved, then the critic's
    early._actor_step(b)
    early.update_targets()
    assert abs(critic_loss(early, b, critic_targets(early, b, noise)) - expected) > 1e-3 * max(1.0, expected)
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)  # the targets as they were
    pairs = [(ln.actor_target, actor_target0, ln.actor), (ln.critic_target, critic_target0, ln.critic)]
    for target, before, online in pairs:  # and then moved once, towards the nets both steps left
        for new, old, on in zip(target.parameters(), before.parameters(), online.parameters()):
            torch.testing.assert_close(new, 0.5 * old + 0.5 * on)


def test_gradients_first_keeps_the_policy_delay():
    ln = make("td3", update_order="gradients_first")  # TD3's delay 2
    actor0 = copy.deepcopy(ln.actor)
    assert "loss/actor" not in ln.update(batch(seed=4))
    assert all(torch.equal(a, c) for a, c in zip(ln.actor.parameters(), actor0.parameters()))
    critic_once = copy.deepcopy(ln.critic)  # the critic after one step: what the second update's actor sees
    b = batch(seed=5)
    expected = actor_loss(critic_once, actor0, b)
    assert abs(actor_loss(ln.critic, actor0, b) - expected) < 1e-12  # nothing has moved it since
    assert ln.update(b)["loss/actor"].item() == pytest.approx(expected, rel=1e-5)
    assert abs(actor_loss(ln.critic, actor0, b) - expected) > 1e-4  # critic_first's critic would differ


def test_policy_delay_skips_the_actor_and_the_target_critic_moves_only_on_update_targets():
    ln = make("td3", polyak=0.75)
    actor0 = copy.deepcopy(ln.actor)
    target0 = copy.deepcopy(ln.critic_target)
    ln.update(batch(seed=4))
    assert all(torch.equal(a, b) for a, b in zip(ln.actor.parameters(), actor0.parameters()))  # delay 2
    ln.update(batch(seed=5))
    assert not all(torch.equal(a, b) for a, b in zip(ln.actor.parameters(), actor0.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(ln.critic_target.parameters(), target0.parameters()))
    online = copy.deepcopy(ln.critic)
    ln.update_targets()
    for new, old, on in zip(ln.critic_target.parameters(), target0.parameters(), online.parameters()):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * on)


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_the_learner_owns_its_target_schedule_cycle_or_actor_step(algo):
    cyc = make(algo, polyak=0.75, policy_delay=1)
    before = copy.deepcopy(cyc.critic_target)
    cyc.update(batch(seed=7))  # target_update cycle: an update leaves the targets alone ...
    assert all(torch.equal(a, b) for a, b in zip(cyc.critic_target.parameters(), before.parameters()))
    online = copy.deepcopy(cyc.critic)
    cyc.end_cycle()  # ... and the end of the cycle moves them once
    for new, old, on in zip(cyc.critic_target.parameters(), before.parameters(), online.parameters()):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * on)
    step = make(algo, polyak=0.75, policy_delay=1, target_update="actor_step")
    before = copy.deepcopy(step.critic_target)
    step.update(batch(seed=7))  # actor_step: every actor step moves them, the end of a cycle does not
    moved = copy.deepcopy(step.critic_target)
    assert not all(torch.equal(a, b) for a, b in zip(moved.parameters(), before.parameters()))
    step.end_cycle()
    assert all(torch.equal(a, b) for a, b in zip(step.critic_target.parameters(), moved.parameters()))


def per_worker_actor_loss(ln, b, rows, demo_rows):
    """One Baselines worker's actor loss: mean over its rows of (-Q1 + action L2), plus the SUM over its
    demo rows that pass the Q-filter of ||pi(s) - a_demo||^2 (paper weights 1, 1)."""
    pi = ln.actor(b.inputs[rows])
    q_pi = ln.critic.q1(b.inputs[rows], pi)
    rl = -q_pi.mean() + pi.square().mean()
    pi_demo = ln.actor(b.inputs[demo_rows])
    with torch.no_grad():
        passes = ln.critic.q1(b.inputs[demo_rows], b.action[demo_rows]) > ln.critic.q1(b.inputs[demo_rows], pi_demo)
    bc = ((pi_demo - b.action[demo_rows]).square().sum(-1) * passes).sum()
    return rl + bc, passes


def test_bc_step_with_four_workers_is_the_sum_of_four_per_worker_losses():
    workers, per_worker, per_worker_demo = 4, 8, 4
    n, n_demo = workers * per_worker, workers * per_worker_demo
    settings = {"dataset": "x", "demo_batch": per_worker_demo, "batch_size": per_worker, "policy_delay": 1}
    ln = make("td3", workers=workers, **settings)
    twin = make("td3", workers=workers, **settings)  # same seed: the same networks
    b = batch(n=n, seed=6, n_demo=n_demo)
    ln.update(b)  # critic step, then the actor step with BC
    twin.critic.load_state_dict(ln.critic.state_dict())  # the critic that actor step saw
    # Worker w: replay rows w*4.. and demo rows 16 + w*4.. (each worker 8 rows, 4 of them demos).
    replay_rows = torch.arange(n - n_demo).view(workers, -1)
    demo_rows = (n - n_demo + torch.arange(n_demo)).view(workers, -1)
    total, passed = torch.zeros(()), []
    for w in range(workers):
        loss, passes = per_worker_actor_loss(twin, b, torch.cat([replay_rows[w], demo_rows[w]]), demo_rows[w])
        total, passed = total + loss, [*passed, passes]
    passes = torch.cat(passed)
    assert 0 < passes.sum() < n_demo  # the filter keeps some demo rows and drops others
    twin.actor_opt.zero_grad()
    total.backward()
    # Baselines adds the workers' gradients; herkit's loss is their mean: the same direction, 1/4 the size.
    for mine, theirs in zip(ln.actor.parameters(), twin.actor.parameters()):
        torch.testing.assert_close(mine.grad * workers, theirs.grad, rtol=1e-5, atol=1e-6)
    twin.actor_opt.step()  # Adam on the summed gradients: the same step, to Adam's eps
    for mine, theirs in zip(ln.actor.parameters(), twin.actor.parameters()):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-5)


def filter_passes(critic, actor, b):
    demo = b.is_demo
    with torch.no_grad():
        return critic.q1(b.inputs[demo], b.action[demo]) > critic.q1(b.inputs[demo], actor(b.inputs[demo]))


@pytest.mark.parametrize("order", ["critic_first", "gradients_first"])
def test_bc_loss_is_the_per_worker_sum_of_passing_rows(order):
    """The logged BC loss: the sum over passing demo rows / workers, not a mean over passing rows; the
    Q-filter reads the critic the actor's step reads (after the critic's step, or before it)."""
    # a large critic step (lr 0.03), so that the filter before it and after it differ on a row
    settings = {"dataset": "x", "demo_batch": 4, "batch_size": 8, "policy_delay": 1, "q_filter": True}
    settings["critic_lr"] = 0.03
    ln = make("td3", workers=2, update_order=order, **settings)
    twin = make("td3", workers=2, **settings)
    b = batch(n=16, seed=7, n_demo=8)
    critic_before = copy.deepcopy(ln.critic)
    metrics = ln.update(b)
    if order == "critic_first":
        twin.critic.load_state_dict(ln.critic.state_dict())
    assert not torch.equal(filter_passes(critic_before, twin.actor, b), filter_passes(ln.critic, twin.actor, b))
    demo = b.is_demo
    with torch.no_grad():
        pi = twin.actor(b.inputs[demo])
        passes = filter_passes(twin.critic, twin.actor, b)
        per_row = (pi - b.action[demo]).square().sum(-1)
    assert 1 < passes.sum() < 8
    expected = (per_row * passes).sum().item() / 2
    assert metrics["demo/bc_loss"].item() == pytest.approx(expected, rel=1e-5)
    assert metrics["demo/q_filter_pass"].item() == pytest.approx(passes.float().mean().item())
    assert abs(per_row.sum().item() / 2 - expected) > 1e-3  # unfiltered would differ
    assert abs(per_row[passes].mean().item() - expected) > 1e-3  # so would a mean over passing rows


def test_terminal_transitions_are_not_bootstrapped_and_the_others_are():
    ln = make("td3")
    b = batch(seed=8)
    move_targets(ln, b)
    terminal = (torch.arange(64) % 3 == 0).float()  # every third transition ended its episode
    b = TensorBatch(b.inputs, b.next_inputs, b.action, b.reward, terminal=terminal)
    noise = smoothing_noise(ln, (64, 2))
    bootstrapped = critic_targets(ln, b, noise)
    y = torch.where(terminal > 0, b.reward.clamp(*CLIP), bootstrapped)  # terminal: the reward alone
    assert not torch.allclose(y, bootstrapped)
    expected = critic_loss(ln, b, y)
    assert ln.update(b)["loss/critic"].item() == pytest.approx(expected, rel=1e-5)


def test_target_clip_follows_the_env_reward_range():
    import dataclasses

    positive = dataclasses.replace(SPEC, reward_range=(0.0, 1.0))  # PointMaze: 1 on success, else 0
    cfg = resolve(make_config({"algo": "ddpg", "hidden_size": 16}), SPEC.horizon)
    assert Learner(positive, cfg.agent, torch.device("cpu"), seed=0).clip_range == pytest.approx((0.0, 10.0))
    assert make("ddpg").clip_range == pytest.approx((-10.0, 0.0))  # Fetch's {-1, 0}, gamma 0.9
    assert make("ddpg", clip_return=False).clip_range is None


def test_td3_updates_the_actor_every_second_step_ddpg_every_step():
    td3, ddpg = make("td3"), make("ddpg")
    assert td3.critic.n == 2 and ddpg.critic.n == 1
    td3_actor = [("loss/actor" in td3.update(batch(seed=i))) for i in range(4)]
    ddpg_actor = [("loss/actor" in ddpg.update(batch(seed=i))) for i in range(4)]
    assert td3_actor == [False, True, False, True] and ddpg_actor == [True] * 4


def test_actor_step_target_update_mode_moves_targets_after_each_actor_step():
    ln = make("td3", target_update="actor_step")
    before = [p.clone() for p in ln.actor_target.parameters()]
    ln.update(batch())
    assert all(torch.equal(a, b) for a, b in zip(before, ln.actor_target.parameters()))
    online = [p.clone() for p in ln.actor.parameters()]
    ln.update(batch())  # actor step -> target step, at TD3's polyak 0.995
    for old, on, new in zip(before, ln.actor.parameters(), ln.actor_target.parameters()):
        torch.testing.assert_close(new, 0.995 * old + 0.005 * on)
    assert not all(torch.equal(a, b) for a, b in zip(online, ln.actor.parameters()))


def test_twin_critics_are_independent_networks():
    ln = make("td3")
    q = ln.critic(batch().inputs, batch().action)
    assert q.shape == (2, 64) and not torch.allclose(q[0], q[1])


@pytest.mark.parametrize("precision", ["bf16", "bf16-hidden"])
def test_bf16_learners_keep_fp32_weights_and_track_fp32(precision):
    fp32, low = make("td3"), make("td3", precision=precision)
    m32, mlow = fp32.update(batch()), low.update(batch())
    assert all(p.dtype == torch.float32 for p in low.critic.parameters())
    assert mlow["loss/critic"].item() == pytest.approx(m32["loss/critic"].item(), rel=0.05)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q = low.critic(batch().inputs, batch().action)
    # bf16-hidden: the critic's output layer computes in fp32 (Q is not rounded to bf16's 8 bits)
    assert q.dtype == (torch.float32 if precision == "bf16-hidden" else torch.bfloat16)


@pytest.mark.parametrize("algo", ["td3", "tqc"])
def test_init_xavier_is_baselines_and_torch_is_nn_linears_own_in_the_actor_and_every_critic(algo):
    """--init: Xavier-uniform weights and zero biases (Baselines, the default), or nn.Linear's own
    init (SB3): weights and biases uniform in +-1/sqrt(fan_in); the critics' ensemble layers alike."""
    for init in ("xavier", "torch"):
        ln = make(algo, init=init, hidden_size=256)
        actor_layers = [m for m in ln.actor.net if isinstance(m, torch.nn.Linear)]
        critic_layers = [*ln.critic.hidden, ln.critic.head]
        hidden_actor, hidden_critic = actor_layers[1].weight, critic_layers[1].weight  # 256 x 256
        for weight, bias, fan_in, fan_out in [
            *((m.weight, m.bias, m.in_features, m.out_features) for m in actor_layers),
            *((m.weight, m.bias, m.weight.shape[1], m.weight.shape[2]) for m in critic_layers),
        ]:
            bound = (6.0 / (fan_in + fan_out)) ** 0.5 if init == "xavier" else fan_in**-0.5
            assert weight.abs().max() <= bound and weight.abs().max() > 0.9 * bound
            if init == "xavier":
                assert not bias.any()
            else:
                assert bias.abs().max() <= bound and bias.abs().max() > 0.5 * bound
        std = (2.0 / 512) ** 0.5 if init == "xavier" else (1.0 / (3 * 256)) ** 0.5  # uniform: bound / sqrt(3)
        assert hidden_actor.std().item() == pytest.approx(std, rel=0.02)
        assert hidden_critic.std().item() == pytest.approx(std, rel=0.02)
    with pytest.raises(ConfigError, match="init"):
        make(algo, init="he")

"""Each learner's update does the matmuls its algorithm needs and no others, counted by hand.

``torch.utils.flop_counter`` counts the matmul FLOPs of one update (forward and backward, every
net) on the paper's networks; the test derives the same number from the layer shapes and the
algorithm's steps. An update that did matmuls it need not (gradients for the critics' weights in the
actor step, which the last test shows; TD3's actor through both critics; an actor step every update
under a policy delay; SAC's next action drawn with gradients) would count more. What costs the same
matmuls (the online actor where the target actor belongs, a missing ``detach`` on a target that no
net upstream needs) is for tests/test_learner.py and tests/test_sac.py, which check the numbers.
``benchmarks/update_bench.py`` reports the same count per update beside its rate (docs/performance.md,
where the time goes).
"""

import contextlib

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from herkit.agents.base import make_learner
from herkit.core.config import make_config, resolve
from herkit.core.spec import EnvSpec
from tests.conftest import tensor_batch

SPEC = EnvSpec("FetchPush-v4", obs_dim=25, goal_dim=3, action_dim=4, max_action=1.0, horizon=50)
IN = SPEC.obs_dim + SPEC.goal_dim
BATCH = 4


def mlp_macs(dims: list[int]) -> int:
    return sum(a * b for a, b in zip(dims, dims[1:]))


def hand_count(algo: str, hidden: int = 256, layers: int = 3, n_quantiles: int = 25) -> float:
    """Multiply-adds per transition of one update, averaged over the policy delay.

    A backward pass costs the forward's multiply-adds once for the weights' gradients and once for
    the inputs' (none for the first layer's input when nothing upstream needs it: the observations).
    """
    soft = algo in ("sac", "tqc")
    out_actor = 2 * SPEC.action_dim if soft else SPEC.action_dim  # a Gaussian actor: mean and log std
    out_critic = n_quantiles if algo == "tqc" else 1
    critics = 1 if algo == "ddpg" else 2
    delay = 2 if algo == "td3" else 1
    actor_dims = [IN, *[hidden] * layers, out_actor]
    critic_dims = [IN + SPEC.action_dim, *[hidden] * layers, out_critic]
    a, c = mlp_macs(actor_dims), mlp_macs(critic_dims)
    a_first, c_first = actor_dims[0] * actor_dims[1], critic_dims[0] * critic_dims[1]
    # the critic step: the next action (the target actor, or SAC's online actor without gradients),
    # the target critics, the critics, and their backward pass (the weights' gradients, the inputs' but the first)
    critic_step = a + critics * c + critics * c + critics * (2 * c - c_first)
    # the actor step: the actor, the critics it maximises (TD3: Q1 alone), the gradient back through
    # them to the action only (their weights are frozen), then the actor's backward pass
    used = 1 if algo == "td3" else critics
    actor_step = a + used * c + used * c + (2 * a - a_first)
    return critic_step + actor_step / delay


def counted(algo: str) -> float:
    """Matmul multiply-adds per transition of one update, averaged over the policy delay, as torch counts them."""
    cfg = resolve(make_config({"algo": algo}), SPEC.horizon)
    learner = make_learner(SPEC, cfg.agent, torch.device("cpu"), seed=0)
    batch = tensor_batch(BATCH, 0, in_dim=IN, action_dim=SPEC.action_dim)
    learner.update(batch)
    learner.update(batch)  # past any first-update setup
    delay = cfg.agent.policy_delay
    counter = FlopCounterMode(display=False)
    with counter:
        for _ in range(delay):
            learner.update(batch)
    return counter.get_total_flops() / 2 / delay / BATCH


@pytest.mark.parametrize("algo", ["td3", "ddpg", "sac", "tqc"])
def test_an_update_costs_exactly_the_matmuls_its_algorithm_needs(algo):
    assert counted(algo) == hand_count(algo)


def test_fetchpush_updates_cost_what_the_performance_notes_say():
    """docs/performance.md: a TQC update at batch 1,024 is 4.68 GFLOP, TD3's 3.24 (per update, delay included)."""
    assert 2 * hand_count("tqc") * 1024 / 1e9 == pytest.approx(4.681, abs=5e-4)
    assert 2 * hand_count("td3") * 1024 / 1e9 == pytest.approx(3.244, abs=5e-4)


@pytest.mark.parametrize("algo, module", [("tqc", "sac"), ("td3", "td3")])
def test_the_count_catches_critic_weight_gradients_in_the_actor_step(algo, module, monkeypatch):
    """A learner that forgot to freeze the critics in the actor step computes their weights' gradients
    too (its optimiser would ignore them: the numbers stay right, the time does not)."""
    monkeypatch.setattr(f"herkit.agents.{module}.frozen", lambda net: contextlib.nullcontext())
    used = 1 if algo == "td3" else 2
    delay = 2 if algo == "td3" else 1
    c = mlp_macs([IN + SPEC.action_dim, 256, 256, 256, 25 if algo == "tqc" else 1])
    assert counted(algo) == hand_count(algo) + used * c / delay

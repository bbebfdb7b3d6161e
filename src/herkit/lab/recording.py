"""Demo sets recorded from a policy: ``herkit demos record`` (a run's checkpoint) and any object with
an env and ``act(obs, goal)`` (the scripted PickAndPlace controller)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from herkit.agents.policy import Policy
from herkit.core.envs import probe
from herkit.core.spec import EnvSpec
from herkit.data.demos import DemoError, DemoSet, concat, empty, select, source_metadata, successful
from herkit.lab.evaluate import EVAL_SEED_SALT
from herkit.runtime import checkpoint
from herkit.runtime.rollout import EnvPool, run_episodes
from herkit.runtime.rundir import resolve_checkpoint


def record_checkpoint(
    path: Path, which: str, episodes: int, seed: int = 0, max_attempts: int | None = None
) -> tuple[DemoSet, int, EnvSpec]:
    """``herkit demos record``: ``episodes`` successful episodes of a run's (or checkpoint's) policy,
    with the source and the checkpoint's epoch in the metadata; also returns the attempts it took and
    the policy's env spec."""
    ckpt = resolve_checkpoint(path, which)
    state = checkpoint.load(ckpt)
    policy = Policy.from_state_dict(state["policy"])
    recorded, attempts = record_from_policy(policy, episodes, seed, max_attempts)
    epoch = state.get("progress", {}).get("epoch")
    meta = source_metadata(
        path if path.is_dir() else ckpt.parent,
        str(ckpt),
        state.get("config", {}).get("agent", {}).get("algo", "?"),
        seed,
        attempts=attempts,
        epoch=epoch,
    )
    epochs = np.full(recorded.n_episodes, epoch if epoch is not None else -1, np.int64)
    return replace(recorded, metadata=meta, epochs=epochs), attempts, policy.spec


def record_from_policy(
    policy: Policy, episodes: int, seed: int = 0, max_attempts: int | None = None, n_envs: int = 10
) -> tuple[DemoSet, int]:
    """Run a policy deterministically on fresh seeds until ``episodes`` successes; return them and the attempts.

    Raises DemoError if ``max_attempts`` (default 20 x episodes) pass first.
    """
    spec, reward_fn = probe(policy.env_id, policy.spec.env_kwargs)
    limit = max_attempts if max_attempts is not None else 20 * episodes
    rng = np.random.default_rng([seed, EVAL_SEED_SALT, 1])
    kept, attempts = empty(spec), 0
    with EnvPool(policy.env_id, min(n_envs, episodes), kwargs=policy.spec.env_kwargs) as pool:
        while kept.n_episodes < episodes and attempts < limit:
            batch = run_episodes(pool, spec, policy.act, rng.integers(0, 2**31 - 1, size=pool.n_envs))
            attempts += pool.n_envs
            kept = concat(kept, successful(batch, spec.env_id, reward_fn))
    if kept.n_episodes < episodes:
        raise DemoError(
            f"the policy produced {kept.n_episodes} successful episodes in {attempts} attempts, fewer than the "
            f"{episodes} asked for (raise --max-attempts, or record from a better checkpoint)"
        )
    return select(kept, np.arange(kept.n_episodes) < episodes), attempts

"""Deterministic evaluation of a Policy on fresh seeds, with a 95% confidence interval."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from herkit.agents.policy import Policy
from herkit.core.envs import env_spec, make_env
from herkit.runtime.rollout import EnvPool, run_many

# Mixed into the seed so evaluation episodes never reuse training or test seeds.
EVAL_SEED_SALT = 0x5EED_E7A1


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (sensible at 0 and 1, unlike Wald)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class EvalResult:
    env_id: str
    episodes: int
    successes: int
    success_rate: float
    ci95_low: float
    ci95_high: float
    mean_return: float
    seed: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        return (
            f"{self.env_id}: success {self.success_rate:.3f} ({self.successes}/{self.episodes}), "
            f"95% CI [{self.ci95_low:.3f}, {self.ci95_high:.3f}], mean return {self.mean_return:.2f}"
        )


def evaluate(policy: Policy, episodes: int, seed: int = 0, n_envs: int = 10) -> EvalResult:
    """Run ``episodes`` deterministic episodes; success = ``is_success`` at the last step."""
    if episodes <= 0:
        raise ValueError("episodes must be > 0")
    kwargs = policy.spec.env_kwargs
    env = make_env(policy.env_id, kwargs)
    spec = env_spec(env, policy.env_id, kwargs)
    env.close()
    rng = np.random.default_rng([seed, EVAL_SEED_SALT])
    with EnvPool(policy.env_id, min(episodes, n_envs), kwargs=kwargs) as pool:
        result = run_many(pool, spec, policy.act, episodes, rng)
    k = int(result.success.sum())
    low, high = wilson_interval(k, episodes)
    return EvalResult(
        env_id=policy.env_id,
        episodes=episodes,
        successes=k,
        success_rate=k / episodes,
        ci95_low=low,
        ci95_high=high,
        mean_return=float(result.returns.mean()),
        seed=seed,
    )

"""Running mean / std normaliser with clipping (Baselines' semantics)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

Reduce = Callable[[np.ndarray], np.ndarray]  # sums a statistic over processes (herkit.runtime.distributed.all_sum)


class Normalizer:
    """Running sums over all data seen; std = sqrt(max(eps^2, var)); outputs clipped.

    Before any update the mean is 0 and the std 1, as in Baselines.
    """

    def __init__(self, size: int, eps: float = 0.01, clip: float = 5.0) -> None:
        self.size, self.eps, self.clip = size, eps, clip
        self.sum = np.zeros(size, np.float64)
        self.sumsq = np.zeros(size, np.float64)
        self.count = 0
        self.mean = np.zeros(size, np.float32)
        self.std = np.ones(size, np.float32)

    def update(self, x: np.ndarray, reduce: Reduce | None = None) -> None:
        """Add ``x``'s statistics; with ``reduce``, every process's (Baselines' MPI normaliser)."""
        x = np.asarray(x, np.float64).reshape(-1, self.size)
        stats = np.concatenate([x.sum(axis=0), np.square(x).sum(axis=0), [x.shape[0]]])
        if reduce is not None:
            stats = reduce(stats)
        self.sum += stats[: self.size]
        self.sumsq += stats[self.size : 2 * self.size]
        self.count += int(stats[-1])
        self._recompute()

    def _recompute(self) -> None:
        if self.count == 0:
            return
        mean = self.sum / self.count
        var = np.maximum(self.eps**2, self.sumsq / self.count - np.square(mean))
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(var).astype(np.float32)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / self.std, -self.clip, self.clip).astype(np.float32, copy=False)

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        # Tensors, not numpy arrays, so checkpoints load with torch.load(weights_only=True).
        return {
            "sum": torch.from_numpy(self.sum.copy()),
            "sumsq": torch.from_numpy(self.sumsq.copy()),
            "count": self.count,
        }

    def load_state_dict(self, state: dict[str, torch.Tensor | int]) -> None:
        sum_, sumsq = state["sum"], state["sumsq"]
        assert isinstance(sum_, torch.Tensor) and isinstance(sumsq, torch.Tensor)
        if sum_.numel() != self.size:
            raise ValueError(f"normaliser size {sum_.numel()} does not match {self.size}")
        self.sum = sum_.numpy().astype(np.float64).copy()
        self.sumsq = sumsq.numpy().astype(np.float64).copy()
        self.count = int(state["count"])
        self._recompute()


class InputNormalizer:
    """Observation and goal normalisers together: raw (obs, goal) -> network input."""

    def __init__(self, obs_dim: int, goal_dim: int, clip_obs: float, eps: float, clip_norm: float) -> None:
        self.clip_obs = clip_obs
        self.obs = Normalizer(obs_dim, eps, clip_norm)
        self.goal = Normalizer(goal_dim, eps, clip_norm)

    def update(self, obs: np.ndarray, goal: np.ndarray, reduce: Reduce | None = None) -> None:
        self.obs.update(np.clip(obs, -self.clip_obs, self.clip_obs), reduce)
        self.goal.update(np.clip(goal, -self.clip_obs, self.clip_obs), reduce)

    def __call__(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Clip raw values, normalise, clip again, concatenate: shape (..., obs_dim + goal_dim)."""
        o = self.obs.normalize(np.clip(obs, -self.clip_obs, self.clip_obs))
        g = self.goal.normalize(np.clip(goal, -self.clip_obs, self.clip_obs))
        return np.concatenate([o, g], axis=-1)

    def state_dict(self) -> dict[str, dict[str, torch.Tensor | int]]:
        return {"obs": self.obs.state_dict(), "goal": self.goal.state_dict()}

    def load_state_dict(self, state: dict[str, dict[str, torch.Tensor | int]]) -> None:
        self.obs.load_state_dict(state["obs"])
        self.goal.load_state_dict(state["goal"])

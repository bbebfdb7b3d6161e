"""Learner batches: replay rows and demo rows, HER-relabelled, normalised, as tensors; and the
normaliser updates from HER-sampled transitions of the episodes as they arrive (Baselines: the
goal statistics include relabelled goals).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from herkit.agents.base import TensorBatch, TensorWindow
from herkit.agents.losses import n_step_weights
from herkit.agents.normalizer import InputNormalizer, Reduce
from herkit.core.config import ConfigError, HerConfig
from herkit.core.errors import TrainingError
from herkit.core.spec import RewardFn
from herkit.data.her import Transitions, as_rows, concat_transitions, sample_transitions
from herkit.data.priority import EnergyPriority
from herkit.data.replay import ReplayBuffer


class BatchSampler:
    """Draws every learner batch of one process: ``rows`` rows, the last ``demo_rows`` from the demos.

    All sampling draws from ``rng`` (the run's "sample" stream), in a fixed order, so a run is
    reproducible from its seed and resumes exactly.
    """

    def __init__(
        self,
        buffer: ReplayBuffer,
        normalizer: InputNormalizer,
        her: HerConfig,
        reward_fn: RewardFn,
        rng: np.random.Generator,
        device: torch.device,
        rows: int,
        demo_buffer: ReplayBuffer | None = None,
        demo_rows: int = 0,
        demo_her: bool = True,
        reduce: Reduce | None = None,
    ) -> None:
        """``reduce`` adds normaliser statistics over processes (distributed.all_sum), as Baselines' MPI did."""
        self.buffer, self.normalizer, self.her, self.reward_fn = buffer, normalizer, her, reward_fn
        self.rng, self.device, self.rows = rng, device, rows
        self.demo_buffer, self.demo_rows = demo_buffer, demo_rows if demo_buffer is not None else 0
        self.demo_prob = her.replay_prob if demo_her else 0.0
        self.reduce = reduce
        self.n_step_weights = n_step_weights(her.n_step, her.n_step_mix, her.n_step_lambda).to(device)
        self.priority = None
        if her.prioritization == "energy":
            if buffer.spec.goal_dim < 3:
                raise ConfigError(
                    f"prioritization energy reads the object's 3-D position from the achieved goal; "
                    f"{buffer.spec.env_id}'s goal has {buffer.spec.goal_dim} values"
                )
            self.priority = EnergyPriority(her.energy_clip, her.energy_temperature)

    def store(self, episodes: Mapping[str, np.ndarray]) -> None:
        """Add new episodes to the replay buffer and the normaliser."""
        try:
            self.buffer.store(episodes, self.rng)
        except ValueError as exc:  # e.g. random overwrite with episodes that ended early
            raise TrainingError(str(exc)) from None
        self.update_normalizer(episodes)

    def update_normalizer(self, episodes: Mapping[str, np.ndarray]) -> None:
        """Normaliser statistics from ``T`` HER-sampled transitions per episode of ``episodes``."""
        rows, h = as_rows(episodes), self.her
        n_steps = int(rows.lengths.sum())  # T per episode for fixed-length envs, as Baselines
        tr = sample_transitions(rows, n_steps, h.replay_strategy, h.replay_prob, self.reward_fn, self.rng)
        self.normalizer.update(tr.obs, tr.goal, self.reduce)

    def sample(self) -> tuple[Transitions, np.ndarray | None]:
        """Replay rows, then the demo rows, and the ``is_demo`` mask (None without demos)."""
        h, n_demo = self.her, self.demo_rows
        replay = self.buffer.sample(
            self.rows - n_demo, h.replay_strategy, h.replay_prob, self.reward_fn, self.rng, h.n_step, self.priority
        )
        if self.demo_buffer is None:
            return replay, None
        demo = self.demo_buffer.sample(n_demo, h.replay_strategy, self.demo_prob, self.reward_fn, self.rng, h.n_step)
        is_demo = np.zeros(self.rows, bool)
        is_demo[self.rows - n_demo :] = True
        return concat_transitions([replay, demo]), is_demo

    def tensors(self, tr: Transitions, is_demo: np.ndarray | None = None) -> TensorBatch:
        """Normalise (obs, goal) and (next obs, goal) and move the batch to the learner's device."""

        def put(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, np.float32)).to(self.device, non_blocking=True)

        window = None
        if tr.window is not None:
            w = tr.window
            batch, n, _ = w.obs.shape
            inputs = self.normalizer(w.obs.reshape(batch * n, -1), np.repeat(tr.goal, n, axis=0))
            window = TensorWindow(
                inputs=put(inputs.reshape(batch, n, -1)),
                reward=put(w.reward),
                steps=torch.from_numpy(w.steps).to(self.device),
                terminal=put(w.terminal),
                weights=self.n_step_weights,
            )
        return TensorBatch(
            inputs=put(self.normalizer(tr.obs, tr.goal)),
            next_inputs=put(self.normalizer(tr.next_obs, tr.goal)),
            action=put(tr.action),
            reward=put(tr.reward),
            is_demo=torch.from_numpy(is_demo).to(self.device) if is_demo is not None else None,
            terminal=put(tr.terminal) if tr.terminal.any() else None,  # None: nothing terminal (Fetch)
            window=window,
        )

    def next_batch(self) -> TensorBatch:
        return self.tensors(*self.sample())

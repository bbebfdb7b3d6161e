"""Energy-based prioritisation of stored episodes (EBP; Zhao and Tresp 2018, "Energy-Based Hindsight
Experience Prioritization"), off by default (``--prioritization energy``).

An episode's trajectory energy is the work done on the object it moves, read off its achieved goals:
their first three values are taken as the object's position, the third its height (as on the Fetch
tasks; herkit cannot check that another env's goal means that). With E_t the object's potential
energy above its start plus its kinetic energy at step t (unit mass, g = 9.81, velocity from one
step's move over ``dt``, fixed at the Fetch tasks' 0.04 s, so ``clip`` is in those units on any env),
and E_0 = 0, each step's energy gain is clipped to [0, ``clip``] and summed over the episode.
Episodes are then drawn with probability proportional to energy^(1 / (temperature + 0.01)) and a
step uniformly within the drawn episode's own length; the 0.01 is the authors' (their code's
``rank_method none``, the default their README's commands use; clip 0.5 is their PickAndPlace value,
their command line's default being 999).

Where we differ from their code: a buffer in which no episode moved the object draws uniformly (their
weights divide by zero); the rotational term for the Shadow hand's quaternion goals, the energy terms'
weights and the rank methods are not offered; the temperature must be > 0. Only the replay buffer is
prioritised: demo rows, futureactual's real goals of other episodes and the normaliser's updates are
drawn uniformly, as before. The workers of one process share one buffer, so its episodes are weighed
against all of the run's (under torchrun, each rank's against its own); Baselines' MPI workers, and so
EBP's, each drew their share of a batch from their own buffer, which the uniform draw cannot tell
apart and the energy draw can, slightly. On an env whose episodes end early, the uniform draw picks a
transition among all stored ones, the energy draw an episode first (as EBP does). An episode in which
the object never moved has energy 0 (or, with contact jitter, nearly 0) and is (almost) never drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herkit.data.her import EpisodeRows

GRAVITY = 9.81
FETCH_DT = 0.04  # seconds per env step on the Fetch tasks (20 substeps of 2 ms)


@dataclass(frozen=True)
class EnergyPriority:
    """The settings of energy-based prioritisation (``her.energy_clip``, ``her.energy_temperature``)."""

    clip: float = 0.5
    temperature: float = 1.0
    dt: float = FETCH_DT


def trajectory_energy(episodes: EpisodeRows, clip: float, dt: float = FETCH_DT) -> np.ndarray:
    """Each stored episode's trajectory energy (n_episodes,), from its achieved goals' positions."""
    ag = episodes.achieved_goal
    if ag.shape[1] < 3:
        raise ValueError(
            f"energy prioritisation reads a 3-D position from the achieved goal; this env's has {ag.shape[1]}"
        )
    lengths, starts = episodes.lengths, episodes.starts
    n = lengths.shape[0]
    ep = np.repeat(np.arange(n), lengths)  # one entry a step: its episode
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)
    t = np.arange(ep.shape[0]) - first + 1  # 1 .. T_i
    rows = starts[ep] + t
    pos, prev, start = ag[rows, :3], ag[rows - 1, :3], ag[starts[ep], :3]
    velocity = (pos - prev) / dt
    energy = GRAVITY * (pos[:, 2] - start[:, 2]) + 0.5 * (velocity**2).sum(axis=1)
    before = np.where(t == 1, 0.0, np.roll(energy, 1))  # E_{t-1}; E_0 = 0
    gain = np.clip(energy - before, 0.0, clip)
    return np.bincount(ep, weights=gain, minlength=n)


def energy_weights(energy: np.ndarray, temperature: float) -> np.ndarray | None:
    """The episodes' draw probabilities, proportional to energy^(1 / (temperature + 0.01)); None (a
    uniform draw) where no episode has energy."""
    power = np.power(np.asarray(energy, np.float64), 1.0 / (temperature + 1e-2))
    total = power.sum()
    if not total > 0:
        return None
    return power / total

"""Energy-based prioritisation (``her.prioritization energy``, EBP): trajectory energies against numbers
worked out by hand, the draw probabilities, the buffer's draws following them, and the setting's CLI
life (config.json, resume, a goal without a position)."""

import json

import numpy as np
import pytest

from herkit.agents.normalizer import InputNormalizer
from herkit.core.config import ConfigError, make_config
from herkit.core.spec import EnvSpec
from herkit.data.batches import BatchSampler
from herkit.data.her import EpisodeRows
from herkit.data.priority import EnergyPriority, energy_weights, trajectory_energy
from herkit.data.replay import ReplayBuffer
from herkit.lab.bitwise import progress
from tests.conftest import QUICK, run_herkit, toy_reward

G = 9.81


def two_episodes() -> EpisodeRows:
    """A (3 steps, rows 5-8) and B (2 steps, rows 0-2), out of order as a ring leaves them; the goal's
    fourth value is not a position and must not count."""
    ag = np.zeros((9, 4), np.float32)
    ag[:, 3] = np.arange(9) * 100.0  # huge moves in the fourth value
    # A: 4 cm along x in step 1 (1 m/s), 2 cm up in step 2 (0.5 m/s), then at rest
    ag[5:9, :3] = [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0.02], [0.04, 0, 0.02]]
    # B: starts 0.5 up, rests one step, rises 10 cm in step 2 (2.5 m/s)
    ag[0:3, :3] = [[1, 1, 0.5], [1, 1, 0.5], [1, 1, 0.6]]
    z = np.zeros((9, 1), np.float32)
    return EpisodeRows(z, ag, z, z, starts=np.array([5, 0]), lengths=np.array([3, 2]),
                       terminated=np.zeros(2, bool), horizon=3)  # fmt: skip


def test_the_energy_of_an_episode_is_the_sum_of_its_clipped_gains_in_potential_and_kinetic_energy():
    # A: E_1 = 0.5 (kinetic 0.5 * 1^2), E_2 = 9.81 * 0.02 + 0.5 * 0.5^2 = 0.3212, E_3 = 0.1962: gains
    # 0.5, -0.18, -0.125, of which only the first (from E_0 = 0) counts
    # B: E_1 = 0 (at rest at its own start height), E_2 = 9.81 * 0.1 + 0.5 * 2.5^2 = 4.106: one gain
    energy = trajectory_energy(two_episodes(), clip=10.0)
    assert energy.tolist() == pytest.approx([0.5, G * 0.1 + 0.5 * 2.5**2], rel=1e-4)
    assert trajectory_energy(two_episodes(), clip=0.3).tolist() == pytest.approx([0.3, 0.3])  # each gain clipped
    # A rises 1 cm, rests, rises 1 cm more: E = 0.129, 0.098, 0.227; two gains of 0.129 each, both under a
    # clip of 0.2 though their sum is not (a clip of the total, or of the level E_t, would give 0.2 or 0.231)
    rows = two_episodes()
    ag = rows.achieved_goal.copy()
    ag[5:9, :3] = [[0, 0, 0], [0, 0, 0.01], [0, 0, 0.01], [0, 0, 0.02]]
    twice = EpisodeRows(rows.obs, ag, rows.desired_goal, rows.action, rows.starts, rows.lengths, rows.terminated, 3)
    rise = G * 0.01 + 0.5 * (0.01 / 0.04) ** 2
    assert trajectory_energy(twice, clip=0.2)[0] == pytest.approx(2 * rise, rel=1e-4) and 2 * rise > 0.2 > rise
    # half the velocities: A's E_1 = 0.125 and E_2 = 0.1962 + 0.03125 is now a gain too (0.102)
    slower = trajectory_energy(two_episodes(), clip=10.0, dt=0.08)
    assert slower.tolist() == pytest.approx([G * 0.02 + 0.5 * 0.25**2, G * 0.1 + 0.5 * 1.25**2], rel=1e-4)


def test_a_goal_without_a_position_is_refused():
    rows = two_episodes()
    flat = EpisodeRows(rows.obs, rows.achieved_goal[:, :2], rows.desired_goal, rows.action, rows.starts,
                       rows.lengths, rows.terminated, rows.horizon)  # fmt: skip
    with pytest.raises(ValueError, match="3-D position"):
        trajectory_energy(flat, clip=0.5)


def test_draw_probabilities_follow_energy_to_the_temperature_and_a_motionless_buffer_draws_uniformly():
    power = 1 / 1.01  # temperature 1 and the authors' 0.01
    expected = np.array([0.0, 1.0, 3.0**power]) / (1 + 3.0**power)
    assert energy_weights(np.array([0.0, 1.0, 3.0]), 1.0).tolist() == pytest.approx(expected.tolist())
    hot = energy_weights(np.array([0.0, 1.0, 3.0]), 99.99)  # exponent 0.01: every moving episode alike
    assert hot[0] == 0.0 and hot[2] / hot[1] == pytest.approx(3.0**0.01)
    assert energy_weights(np.zeros(4), 1.0) is None


def store_moving(buffer: ReplayBuffer, speeds: list[float], lengths: list[int] | None = None) -> None:
    """Episodes of T = 5 whose object moves along x at ``speeds`` (x 0.04 m a step per 1 m/s)."""
    n, horizon = len(speeds), buffer.spec.horizon
    ag = np.zeros((n, horizon + 1, 3), np.float32)
    ag[:, :, 0] = np.asarray(speeds)[:, None] * 0.04 * np.arange(horizon + 1)[None, :]
    episodes = {
        "obs": np.zeros((n, horizon + 1, 2), np.float32),
        "achieved_goal": ag,
        "desired_goal": np.full((n, horizon, 3), 9.0, np.float32),
        "action": np.zeros((n, horizon, 2), np.float32),
    }
    if lengths is not None:
        episodes = {**episodes, "lengths": np.asarray(lengths), "terminated": np.ones(n, bool)}
    buffer.store(episodes, np.random.default_rng(0))


def test_the_buffer_draws_episodes_by_energy_and_steps_uniformly_within_them():
    spec = EnvSpec("Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)
    buffer = ReplayBuffer(spec, 100)
    store_moving(buffer, [0.0, 1.0, 2.0])  # energies 0, 0.5, 2 (one gain each, at step 1)
    priority = EnergyPriority(clip=10.0, temperature=1.0)
    weights = buffer.episode_weights(priority)
    expected = energy_weights(np.array([0.0, 0.5, 2.0]), 1.0)
    assert weights.tolist() == pytest.approx(expected.tolist())
    tr = buffer.sample(30_000, "future", 0.8, toy_reward, np.random.default_rng(1), priority=priority)
    share = np.bincount(tr.episode, minlength=3) / 30_000
    assert share[0] == 0.0 and share.tolist() == pytest.approx(expected.tolist(), abs=0.01)
    assert np.bincount(tr.t, minlength=5).min() > 0.18 * 30_000 and tr.t.max() == 4  # each step alike
    uniform = buffer.sample(3_000, "future", 0.8, toy_reward, np.random.default_rng(1))
    assert (uniform.episode == 0).mean() == pytest.approx(1 / 3, abs=0.04)
    # a new episode changes the weights (computed once per stored batch), and a restored buffer has them
    store_moving(buffer, [3.0])
    assert buffer.episode_weights(priority).tolist() == pytest.approx(
        energy_weights(np.array([0.0, 0.5, 2.0, 4.5]), 1.0).tolist()
    )
    restored = ReplayBuffer(spec, 100)
    restored.load_state_arrays(buffer.state_arrays())
    assert restored.episode_weights(priority).tolist() == buffer.episode_weights(priority).tolist()
    before = ReplayBuffer(spec, 100)
    store_moving(before, [0.0, 1.0, 2.0])
    buffer.load_state_arrays(before.state_arrays())  # the same buffer, an older snapshot: no stale weights
    assert buffer.episode_weights(priority).tolist() == pytest.approx(expected.tolist())


def test_energies_kept_per_episode_match_a_full_recompute_as_the_ring_wraps_grows_and_overwrites():
    # each episode's energy is computed once and kept with its slot: a slot written again (fifo wrap,
    # random overwrite), the slot table growing for short episodes, a restore or another clip must
    # each give exactly the weights of computing every live episode afresh
    spec = EnvSpec("Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)
    rng = np.random.default_rng(3)
    # full first, then short ones: the slot table grows while its oldest live slot is not slot 0
    short_lengths = [[5, 5], [5, 5], [1, 1], [2, 1], [1, 2], [3, 1], [1, 1], [4, 2], [1, 1]]
    for overwrite, short in (("fifo", False), ("fifo", True), ("random", False)):
        buffer = ReplayBuffer(spec, 20, overwrite=overwrite)  # 4 full episodes' rows
        for step in range(9):
            speeds = rng.uniform(0.0, 3.0, size=2).tolist()
            lengths = short_lengths[step] if short else None
            store_moving(buffer, speeds, lengths)
            priority = EnergyPriority(clip=10.0, temperature=1.0)
            fresh = energy_weights(trajectory_energy(buffer.episodes(), 10.0), 1.0)
            assert buffer.episode_weights(priority).tolist() == fresh.tolist(), (overwrite, short, step)
        grew = buffer.n_slots > 4
        assert grew == short, "the short episodes must outgrow the slot table, the full ones not"
        # restored into a buffer that holds other episodes' energies already: none of them survive
        used = ReplayBuffer(spec, 20, overwrite=overwrite)
        store_moving(used, [2.5, 0.1, 1.7, 0.4])
        used.episode_weights(priority)
        used.load_state_arrays(buffer.state_arrays())
        assert used.episode_weights(priority).tolist() == fresh.tolist()
        priority = EnergyPriority(clip=0.7, temperature=1.0)
        fresh = energy_weights(trajectory_energy(buffer.episodes(), 0.7), 1.0)
        assert buffer.episode_weights(priority).tolist() == fresh.tolist()


def test_a_step_is_drawn_within_the_drawn_episode_s_own_length():
    spec = EnvSpec("Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)
    buffer = ReplayBuffer(spec, 100)
    store_moving(buffer, [1.0, 1.0, 0.0], lengths=[2, 5, 5])  # equal energy (one gain at step 1)
    priority = EnergyPriority(clip=10.0, temperature=1.0)
    tr = buffer.sample(20_000, "future", 0.8, toy_reward, np.random.default_rng(2), priority=priority)
    lengths = np.array([2, 5, 5])
    assert (tr.t < lengths[tr.episode]).all() and set(np.unique(tr.episode)) == {0, 1}
    short = tr.t[tr.episode == 0]
    assert (short == 0).mean() == pytest.approx(0.5, abs=0.02)  # uniform over its 2 steps
    assert (tr.episode == 0).mean() == pytest.approx(0.5, abs=0.02)  # by energy, not by length


def test_the_batch_sampler_passes_the_setting_and_refuses_a_goal_without_a_position():
    spec = EnvSpec("Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)
    buffer = ReplayBuffer(spec, 100)
    store_moving(buffer, [0.0, 1.0])
    her = make_config({"prioritization": "energy", "energy_clip": 10.0}).her
    normalizer = InputNormalizer(2, 3, 200.0, 0.01, 5.0)
    sampler = BatchSampler(buffer, normalizer, her, toy_reward, np.random.default_rng(1), "cpu", rows=256)
    assert sampler.priority == EnergyPriority(10.0, 1.0)
    tr, _ = sampler.sample()
    assert (tr.episode == 1).all()  # episode 0 never moved
    flat = EnvSpec("Flat-v0", obs_dim=2, goal_dim=2, action_dim=2, max_action=1.0, horizon=5)
    with pytest.raises(ConfigError, match="Flat-v0's goal has 2 values"):
        BatchSampler(ReplayBuffer(flat, 100), InputNormalizer(2, 2, 200.0, 0.01, 5.0), her, toy_reward,
                     np.random.default_rng(1), "cpu", rows=256)  # fmt: skip


def test_a_temperature_other_than_the_default_reaches_the_draw():
    # energies 0.5 and 2 (speeds 1 and 2): at temperature 0.5 the draw is 1 : 4^(1 / 0.51) = 1 : 15.1,
    # at the default 1 it would be 1 : 3.95; the sampler must pass the setting and the buffer's kept
    # weights must follow a change of temperature alone
    spec = EnvSpec("Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)
    buffer = ReplayBuffer(spec, 100)
    store_moving(buffer, [1.0, 2.0])
    her = make_config({"prioritization": "energy", "energy_clip": 10.0, "energy_temperature": 0.5}).her
    normalizer = InputNormalizer(2, 3, 200.0, 0.01, 5.0)
    sampler = BatchSampler(buffer, normalizer, her, toy_reward, np.random.default_rng(1), "cpu", rows=20_000)
    assert sampler.priority == EnergyPriority(10.0, 0.5)
    tr, _ = sampler.sample()
    sharp = 4.0 ** (1 / 0.51) / (1 + 4.0 ** (1 / 0.51))
    assert (tr.episode == 1).mean() == pytest.approx(sharp, abs=0.01)  # 0.938; at temperature 1 0.798
    default = buffer.episode_weights(EnergyPriority(10.0, 1.0))
    assert default[1] == pytest.approx(4.0 ** (1 / 1.01) / (1 + 4.0 ** (1 / 1.01)))
    assert buffer.episode_weights(EnergyPriority(10.0, 0.5))[1] == pytest.approx(sharp)


@pytest.mark.integration
def test_an_energy_prioritised_run_records_and_keeps_its_setting(tmp_path, capsys):
    from herkit.cli import main

    run = tmp_path / "run"
    args = ("--prioritization", "energy", "--energy-clip", "0.3")
    assert run_herkit("train", *QUICK, "--epochs", "1", *args, "--out", str(run)).returncode == 0
    assert main(["train", "--resume", str(run), "--prioritization", "none"]) == 2
    assert "--resume cannot change prioritization" in capsys.readouterr().err
    assert run_herkit("train", "--resume", str(run), "--epochs", "2").returncode == 0
    saved = json.loads((run / "config.json").read_text())["config"]["her"]
    assert saved["prioritization"] == "energy" and saved["energy_clip"] == 0.3 and saved["energy_temperature"] == 1.0
    assert len((run / "progress.csv").read_text().splitlines()) == 3
    straight = tmp_path / "straight"  # the same two epochs uninterrupted: the resumed run is exact
    assert run_herkit("train", *QUICK, "--epochs", "2", *args, "--out", str(straight)).returncode == 0
    assert progress(run) == progress(straight)
    assert main(["train", "--env", "FetchPush-v4", "--prioritization", "energy", "--print-config"]) == 0
    shown = capsys.readouterr().out
    assert 'prioritization = "energy"' in shown and "Zhao and Tresp" in shown

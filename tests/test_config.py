import pytest
from hypothesis import given
from hypothesis import strategies as st

from herkit.config import ConfigError, coerce, describe, load_file, make_config, resolve


def test_defaults_are_the_paper_recipe():
    c = resolve(make_config(), horizon=50)
    assert (c.agent.hidden_size, c.agent.hidden_layers, c.agent.actor_lr, c.agent.critic_lr) == (256, 3, 1e-3, 1e-3)
    assert (c.agent.polyak, c.agent.action_l2, c.agent.clip_obs, c.agent.clip_norm) == (0.95, 1.0, 200.0, 5.0)
    assert c.agent.gamma == pytest.approx(0.98)
    assert (c.train.batch_size, c.train.buffer_size, c.train.rollouts_per_worker) == (256, 10**6, 2)
    assert (c.train.batches_per_cycle, c.train.test_rollouts, c.train.random_eps, c.train.noise_eps) == (
        40,
        10,
        0.3,
        0.2,
    )
    assert c.her.replay_strategy == "future" and c.her.replay_prob == pytest.approx(0.8)
    assert c.train.cycles == 10  # FetchReach
    assert resolve(make_config({"env_id": "FetchPush-v4"}), 50).train.cycles == 50


def test_algo_switches():
    td3 = resolve(make_config({"algo": "td3"}), 50).agent
    ddpg = resolve(make_config({"algo": "ddpg"}), 50).agent
    assert (td3.n_critics, td3.target_noise, td3.policy_delay) == (2, 0.2, 2)
    assert (ddpg.n_critics, ddpg.target_noise, ddpg.policy_delay) == (1, 0.0, 1)
    mixed = resolve(make_config({"algo": "ddpg", "n_critics": 2}), 50).agent
    assert mixed.n_critics == 2 and mixed.policy_delay == 1  # explicit settings win


def test_replay_k_and_prob():
    assert resolve(make_config({"replay_k": 0}), 50).her.replay_prob == 0.0
    assert resolve(make_config({"replay_k": 1}), 50).her.replay_prob == 0.5
    assert resolve(make_config({"replay_prob": 0.3}), 50).her.replay_prob == 0.3
    assert resolve(make_config({"replay_strategy": "none"}), 50).her.replay_prob == 0.0


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"batch_size": 0}, "batch_size must be > 0"),
        ({"epochs": -1}, "epochs must be >= 0"),
        ({"replay_prob": 1.5}, r"replay_prob must be in \[0, 1\]"),
        ({"replay_prob": -0.1}, r"replay_prob must be in \[0, 1\]"),
        ({"algo": "sac"}, "algo must be one of ddpg, td3"),
        ({"gamma": 1.0}, r"gamma must be in \[0, 1\)"),
        ({"workers": 0}, "workers must be > 0"),
        ({"overlap": True, "env_processes": 0}, "env_processes must be > 0"),
        ({"env_processes": -1}, "env_processes must be >= 0"),
        ({"actor_lr": "nan"}, "actor_lr must be finite"),
        ({"n_critics": 3}, "n_critics must be 1 or 2"),
        ({"replay_strategy": "past"}, "replay_strategy must be one of"),
    ],
)
def test_invalid_settings_rejected(overrides, message):
    with pytest.raises(ConfigError, match=message):
        resolve(make_config(overrides), 50)


def test_type_errors_and_unknown_keys():
    with pytest.raises(ConfigError, match="batch_size must be int"):
        make_config({"batch_size": "lots"})
    with pytest.raises(ConfigError, match="batch_size must be int"):
        make_config({"batch_size": 2.5})
    with pytest.raises(ConfigError, match="unknown config key 'bogus'"):
        make_config({"bogus": 1})


def test_toml_and_yaml_files(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[agent]\nalgo = "ddpg"\n[train]\nbatch_size = 128\nseed = 3\n')
    yaml = tmp_path / "c.yaml"
    yaml.write_text("algo: ddpg\ntrain:\n  batch-size: 64\n")
    assert make_config(load_file(toml)).train.batch_size == 128
    c = make_config(load_file(yaml))
    assert c.agent.algo == "ddpg" and c.train.batch_size == 64
    bad = tmp_path / "bad.toml"
    bad.write_text("[train\n")
    with pytest.raises(ConfigError, match="cannot parse"):
        load_file(bad)
    unknown = tmp_path / "u.toml"
    unknown.write_text("[train]\nbatch = 1\n")
    with pytest.raises(ConfigError, match="unknown key 'batch' in section"):
        load_file(unknown)


def test_describe_round_trips_through_toml(tmp_path):
    c = resolve(make_config({"algo": "ddpg", "seed": 9}), 50)
    text = describe(c)
    assert "# ddpg | td3" in text and "polyak = 0.95" in text
    path = tmp_path / "resolved.toml"
    path.write_text(text)
    assert resolve(make_config(load_file(path)), 50) == c


@given(st.integers(-(10**9), 10**9))
def test_coerce_int_from_any_spelling(n):
    assert coerce("seed", str(n)) == n and coerce("seed", n) == n


@given(st.text(max_size=8))
def test_coerce_never_crashes_on_text(s):
    try:
        value = coerce("batch_size", s)
    except ConfigError:
        return
    assert isinstance(value, int)


@given(st.one_of(st.floats(allow_nan=True), st.integers(), st.booleans(), st.text(max_size=6)))
def test_validate_either_accepts_or_raises_config_error(value):
    try:
        c = resolve(make_config({"replay_prob": value}), 50)
    except ConfigError:
        return
    assert 0.0 <= c.her.replay_prob <= 1.0

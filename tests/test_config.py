import dataclasses

import pytest
import torch
from hypothesis import example, given
from hypothesis import strategies as st

from herkit.core import registry
from herkit.core.config import (
    AUTO,
    ConfigError,
    coerce,
    describe,
    from_dict,
    load_file,
    make_config,
    require_resolved,
    resolve,
    return_span,
)
from herkit.core.spec import EnvSpec


def test_defaults_are_the_paper_recipe():
    c = resolve(make_config(), 50)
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


def test_fast_preset_is_tqc_bf16_hidden_with_half_the_updates_and_everything_else_the_paper(tmp_path):
    paper, fast = resolve(make_config(), 50), resolve(make_config({"preset": "fast"}), 50, bf16_kernels=True)
    assert (fast.agent.algo, fast.agent.precision, fast.train.batches_per_cycle) == ("tqc", "bf16-hidden", 20)
    assert fast.train.preset == "fast" and paper.train.preset == "paper"
    changed = _changed(fast, paper)
    derived_from_tqc = {(s, k) for s, k in _changed(resolve(make_config({"algo": "tqc"}), 50), paper) if s == "agent"}
    # What differs: the preset's three values, its name, and what resolve() derives from algo=tqc.
    preset = {("train", "preset"), ("agent", "algo"), ("agent", "precision"), ("train", "batches_per_cycle")}
    assert changed == preset | derived_from_tqc and ("agent", "policy_delay") in derived_from_tqc
    # The file and the command line stay above the preset; a saved config comes back the same.
    over = make_config({"preset": "fast", "algo": "sac", "batches_per_cycle": 40})
    assert (over.agent.algo, over.agent.precision, over.train.batches_per_cycle) == ("sac", AUTO, 40)
    path = tmp_path / "c.toml"
    path.write_text('[train]\npreset = "fast"\nbatches_per_cycle = 30\n')
    from_file = make_config(load_file(path))
    assert (from_file.agent.algo, from_file.train.batches_per_cycle) == ("tqc", 30)
    assert from_dict(fast.to_dict()) == fast
    # What --resume and load_policy rebuild: the saved values stay above the preset they name ...
    resumed = from_dict(resolve(over, 50).to_dict())
    assert (resumed.agent.algo, resumed.train.batches_per_cycle) == ("sac", 40)
    # ... and a saved config keeps loading if its preset is renamed or removed (it holds every value).
    gone = fast.to_dict()
    gone["train"]["preset"] = "renamed-since"
    back = from_dict(gone)
    assert back.train.preset == "renamed-since"
    assert dataclasses.replace(back, train=dataclasses.replace(back.train, preset="fast")) == fast
    with pytest.raises(ConfigError, match="preset must be one of paper, fast, fast-pnp; got 'quick'"):
        make_config({"preset": "quick"})


def test_fast_pnp_preset_is_fast_with_energy_prioritisation_and_nothing_else():
    fast = resolve(make_config({"preset": "fast"}), 50, bf16_kernels=False)
    pnp = resolve(make_config({"preset": "fast-pnp"}), 50, bf16_kernels=False)
    assert (pnp.agent.algo, pnp.agent.precision, pnp.train.batches_per_cycle) == ("tqc", "fp32", 20)
    assert (pnp.her.prioritization, fast.her.prioritization) == ("energy", "none")
    assert _changed(pnp, fast) == {("train", "preset"), ("her", "prioritization")}
    # EBP's own values stay the defaults (its PickAndPlace clip, temperature 1), and stay settable.
    assert (pnp.her.energy_clip, pnp.her.energy_temperature) == (0.5, 1.0)
    assert make_config({"preset": "fast-pnp", "prioritization": "none"}).her.prioritization == "none"


def test_precision_auto_is_bf16_hidden_only_where_the_device_has_bf16_kernels():
    """The fast preset's precision: on a CPU with AVX2 only, bf16 matmuls are emulated (57-66x slower than
    fp32 per update), so there the preset runs in fp32; a precision the user names is kept on any machine, and a
    saved (resolved) config brings back what the run used, wherever it resumes."""
    fast = make_config({"preset": "fast"})
    assert fast.agent.precision is AUTO
    assert resolve(fast, 50, bf16_kernels=True).agent.precision == "bf16-hidden"
    on_avx2 = resolve(fast, 50, bf16_kernels=False)
    assert on_avx2.agent.precision == "fp32" and on_avx2.train.batches_per_cycle == 20
    for named in ("bf16", "bf16-hidden", "fp32"):
        config = make_config({"preset": "fast", "precision": named})
        assert {resolve(config, 50, bf16_kernels=k).agent.precision for k in (True, False)} == {named}
    assert from_dict(resolve(fast, 50, bf16_kernels=True).to_dict()).agent.precision == "bf16-hidden"
    assert resolve(make_config(), 50, bf16_kernels=True).agent.precision == "fp32"  # the paper's recipe
    with pytest.raises(ValueError, match="resolved config"):
        require_resolved(fast.agent)
    # Without an answer, resolve asks this machine (what --print-config shows here)
    from herkit.core import machine

    expected = "bf16-hidden" if machine.bf16_kernels(torch.device("cpu")) else "fp32"
    assert resolve(make_config({"preset": "fast", "device": "cpu"}), 50).agent.precision == expected


def _changed(a, b):
    return {(s, k) for s, values in a.to_dict().items() for k, v in values.items() if v != b.to_dict()[s][k]}


def test_replay_k_is_the_one_knob_and_strategy_none_the_one_switch():
    assert resolve(make_config({"replay_k": 1}), 50).her.replay_prob == 0.5
    assert resolve(make_config({"replay_k": "inf"}), 50).her.replay_prob == 1.0
    assert resolve(make_config({"replay_strategy": "none"}), 50).her.replay_prob == 0.0
    with pytest.raises(ConfigError, match="replay_k must be > 0"):
        resolve(make_config({"replay_k": 0}), 50)
    with pytest.warns(FutureWarning, match="replay_prob is replaced by replay_k"):
        old = resolve(make_config({"replay_prob": 0.75}), 50).her
    assert old.replay_k == pytest.approx(3.0) and old.replay_prob == pytest.approx(0.75)
    with pytest.raises(ConfigError, match="replay-strategy none"):
        make_config({"replay_prob": 0.0})


def test_old_names_still_work_with_a_warning():
    with pytest.warns(FutureWarning, match="env_processes is now called rollout_processes"):
        c = make_config({"env_processes": 3, "overlap": True, "fast_obs": False})
    assert (c.train.rollout_processes, c.train.overlap_rollouts, c.env.fetch_fast_obs) == (3, True, False)
    with pytest.warns(FutureWarning, match="loss_weights is replaced"):
        d = make_config({"loss_weights": "baselines"}).demos
    assert (d.rl_weight, d.bc_weight) == (0.001, 0.0078)
    with pytest.warns(FutureWarning, match="fused_mlp has no effect"):
        make_config({"fused_mlp": True})
    # a saved config of an older run (both replay_k and replay_prob, old key names) loads quietly
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        old = from_dict(
            {"her": {"replay_k": 4.0, "replay_prob": 0.8}, "train": {"env_processes": None, "overlap": False},
             "demos": {"demos": "teacher/demos", "loss_weights": "paper", "rl_weight": 1.0, "bc_weight": 1.0}}
        )  # fmt: skip
    assert old.her.replay_k == 4.0 and old.demos.dataset == "teacher/demos"


def test_auto_fields_follow_env_and_settings_and_explicit_values_win():
    push, reach = (resolve(make_config({"env_id": e}), 50) for e in ("FetchPush-v4", "FetchReach-v4"))
    assert (push.train.workers, push.train.cycles) == (4, 50) and (reach.train.workers, reach.train.cycles) == (1, 10)
    assert resolve(make_config({"env_id": "FetchPush-v4", "workers": 2}), 50).train.workers == 2
    assert resolve(make_config({"target_update": "actor_step"}), 50).agent.polyak == 0.995
    assert resolve(make_config({"target_update": "actor_step", "polyak": 0.9}), 50).agent.polyak == 0.9
    assert resolve(make_config(), 50).agent.polyak == 0.95
    assert resolve(make_config({"env_id": "FetchPush-v4"}), 50).agent.target_update == "cycle"
    assert resolve(make_config(), 100).agent.gamma == pytest.approx(0.99)


@pytest.mark.parametrize("env_id", ["tests.goal_envs:PointMass-v0", "PointMaze_UMaze-v3", "HandReach-v3"])
def test_goal_envs_beyond_fetch_get_one_worker_and_targets_moved_5_percent_at_each_actor_step(env_id):
    """The generality benchmark's defaults (issue 35); the paper's Fetch tasks keep the paper's recipe."""
    other = resolve(make_config({"env_id": env_id}), 50)
    assert (other.train.workers, other.agent.target_update, other.agent.polyak) == (1, "actor_step", 0.95)
    assert other.train.cycles == 50
    assert resolve(make_config({"env_id": env_id, "processes": 2}), 50).train.workers == 2  # one per process
    for fetch, workers in (("FetchPush-v4", 4), ("gymnasium_robotics:FetchPickAndPlace-v4", 4), ("FetchReach-v4", 1)):
        paper = resolve(make_config({"env_id": fetch}), 50)
        assert (paper.train.workers, paper.agent.target_update, paper.agent.polyak) == (workers, "cycle", 0.95)
    explicit = {"env_id": env_id, "workers": 4, "target_update": "cycle", "polyak": 0.9}
    chosen = resolve(make_config(explicit), 50)
    assert (chosen.train.workers, chosen.agent.target_update, chosen.agent.polyak) == (4, "cycle", 0.9)
    # actor_step asked for on a Fetch task keeps the TD3 paper's 0.995; elsewhere 0.95 as SB3's tau
    assert resolve(make_config({"env_id": "FetchPush-v4", "target_update": "actor_step"}), 50).agent.polyak == 0.995
    assert resolve(make_config({"env_id": env_id, "target_update": "actor_step"}), 50).agent.polyak == 0.95
    assert make_config().agent.gamma is AUTO and resolve(make_config(), 50).resolved


def test_the_span_of_returns_is_the_horizon_for_rewards_of_minus_one_and_one_reward_for_a_success_that_ends_it():
    assert return_span((-1.0, 0.0), False, 0.98) == pytest.approx(50)  # Fetch: [-50, 0]
    assert return_span((-1.0, 0.0), False, 1 - 1 / 16) == pytest.approx(16)  # BitFlip
    assert return_span((-1.0, 0.0), True, 1 - 1 / 16) == pytest.approx(16)  # never reached: -16; at once: 0
    assert return_span((0.0, 1.0), True, 1 - 1 / 300) == pytest.approx(1)  # PointMaze: [0, 1]
    assert return_span((0.0, 1.0), False, 1 - 1 / 300) == pytest.approx(300)  # a success paid at every step


def env(env_id, horizon, reward_range=(-1.0, 0.0), ends_on_success=False):
    return EnvSpec(env_id, 4, 2, 2, 1.0, horizon, reward_range=reward_range, ends_on_success=ends_on_success)


def test_off_fetch_the_action_penalty_is_lowered_where_the_returns_span_less_than_ten_and_never_raised():
    """Baselines' 1.0 against Fetch's Q in [-50, 0]; the generality benchmark: PointMaze (Q in [0, 1]) does
    not learn at 1.0 and does at 0.1 and 0.02, BitFlip (16 steps) learns better at 1.0 than at 0.32."""
    maze = env("PointMaze_UMaze-v3", 300, (0.0, 1.0), ends_on_success=True)
    for algo, l2 in (("td3", 0.1), ("ddpg", 0.1), ("sac", 0.0), ("tqc", 0.0)):
        assert resolve(make_config({"env_id": maze.env_id, "algo": algo}), maze).agent.action_l2 == pytest.approx(l2)
    short = env(maze.env_id, 100, (0.0, 1.0), ends_on_success=True)  # the span, not the horizon
    assert resolve(make_config({"env_id": maze.env_id}), short).agent.action_l2 == pytest.approx(0.1)
    for horizon in (16, 50, 100):  # BitFlip, PointMass and HandReach, BlockRotateZ: rewards -1 / 0 keep 1.0
        for ends in (False, True):
            spec = env("tests.goal_envs:BitFlip-v0", horizon, ends_on_success=ends)
            assert resolve(make_config({"env_id": spec.env_id}), spec).agent.action_l2 == 1.0
    assert resolve(make_config({"env_id": "tests.goal_envs:BitFlip-v0"}), 5).agent.action_l2 == pytest.approx(0.5)
    small = env("tests.goal_envs:BitFlip-v0", 16, (-0.1, 0.0))
    assert resolve(make_config({"env_id": small.env_id}), small).agent.action_l2 == pytest.approx(0.16)
    for asked in (0.5, 1.0):  # asked for: kept, Baselines' 1.0 included
        assert resolve(make_config({"env_id": maze.env_id, "action_l2": asked}), maze).agent.action_l2 == asked
    # the span comes from the resolved gamma, not the horizon: 5 steps at gamma 0.95 span 20
    assert resolve(make_config({"env_id": "tests.goal_envs:BitFlip-v0", "gamma": 0.95}), 5).agent.action_l2 == 1.0
    assert resolve(make_config({"env_id": "tests.goal_envs:BitFlip-v0"}), 3).agent.action_l2 == 0.3  # exactly
    # the paper's Fetch tasks keep Baselines' penalty whatever their rewards
    fetch = env("FetchPush-v4", 10, (0.0, 1.0), ends_on_success=True)
    assert resolve(make_config({"env_id": fetch.env_id}), fetch).agent.action_l2 == 1.0
    assert "the span of its returns" in describe(resolve(make_config({"env_id": maze.env_id}), maze))
    assert "the span of its returns" not in describe(resolve(make_config({"env_id": fetch.env_id}), fetch))
    soft = resolve(make_config({"env_id": maze.env_id, "algo": "sac"}), maze)
    assert "the span of its returns" not in describe(soft)  # nothing to scale


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"batch_size": 0}, "batch_size must be > 0"),
        ({"epochs": -1}, "epochs must be >= 0"),
        ({"replay_k": -1}, r"replay_k must be > 0"),
        ({"algo": "ppo"}, "algo must be one of ddpg, td3, sac, tqc"),
        ({"gamma": 1.0}, r"gamma must be in \[0, 1\)"),
        ({"workers": 0}, "workers must be > 0"),
        ({"overlap_rollouts": True, "rollout_processes": 0}, "rollout_processes must be > 0"),
        ({"rollout_processes": -1}, "rollout_processes must be >= 0"),
        ({"stop_at_success": 1.5}, r"stop_at_success must be in \[0, 1\]"),
        ({"actor_lr": "nan"}, "actor_lr must be finite"),
        ({"n_critics": 3}, "n_critics must be 1 or 2 for td3"),
        ({"algo": "tqc", "drop_quantiles": 25}, r"drop_quantiles \(25\) must be smaller"),
        ({"algo": "sac", "update_order": "gradients_first"}, "gradients_first: sac implements critic_first only"),
        ({"algo": "tqc", "update_order": "gradients_first"}, "gradients_first: tqc implements critic_first only"),
        ({"update_order": "x"}, "update_order must be one of critic_first, gradients_first; got 'x'"),
        ({"precision": "fp16"}, r"precision must be one of fp32, bf16, bf16-hidden, auto; got 'fp16'"),
        ({"target_update": "never"}, "target_update must be one of cycle, actor_step, auto;"),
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
    assert "# ddpg: " in text and " | td3: " in text and "polyak = 0.95" in text
    path = tmp_path / "resolved.toml"
    path.write_text(text)
    assert resolve(make_config(load_file(path)), 50) == c


@given(st.integers(-(10**9), 10**9))
def test_coerce_int_from_any_spelling(n):
    assert coerce("seed", str(n)) == n and coerce("seed", n) == n


@example("1.5e0")
@example("1e999")
@example("none")
@example("2E3")
@given(st.text(max_size=8))
def test_coerce_accepts_exactly_the_texts_that_spell_an_int(s):
    expected = None
    try:
        if "e" in s.lower():  # 1e6 spells an int, 1.5e0 and 1e999 do not
            f = float(s)
            expected = int(f) if f.is_integer() else None
        else:
            expected = int(s)
    except ValueError:
        pass
    try:
        value = coerce("batch_size", s)
    except ConfigError as exc:
        assert expected is None, f"{s!r} spells {expected} but was refused"
        assert "batch_size" in str(exc)
        return
    assert value == expected and type(value) is int


@example("none")
@example(float("nan"))
@example(True)
@example("0.5")
@example("inf")
@given(st.one_of(st.floats(allow_nan=True), st.integers(), st.booleans(), st.text(max_size=6)))
def test_replay_k_is_accepted_exactly_when_positive(value):
    try:
        number = float(value) if not isinstance(value, bool) else None
    except ValueError:
        number = None
    valid = number is not None and number > 0  # NaN fails the comparison; inf means always relabel
    try:
        c = resolve(make_config({"replay_k": value}), 50)
    except ConfigError:
        assert not valid, f"{value!r} was refused"
        return
    assert valid, f"{value!r} was accepted"
    assert c.her.replay_k == number and c.her.replay_prob == 1.0 - 1.0 / (1.0 + number)


def test_the_first_line_names_what_differs_from_the_registered_algorithm():
    def changed(**overrides):
        return registry.departures(resolve(make_config(overrides), 50).agent)

    assert changed() == [] and changed(algo="ddpg") == [] and changed(algo="tqc") == []
    assert changed(n_critics=1) == ["n_critics 1"] and changed(algo="ddpg", n_critics=2) == ["n_critics 2"]
    assert changed(n_critics=2, target_noise=0.2, policy_delay=2) == []  # TD3's own values, named or not
    assert changed(target_noise_dims="0,1,2", action_l2=0.0) == ["action_l2 0.0", "target_noise_dims 0,1,2"]
    assert changed(algo="ddpg", update_order="gradients_first") == ["update_order gradients_first"]
    assert changed(algo="sac", entropy_in_target=False) == ["no entropy in the target"]
    assert changed(algo="tqc", entropy_in_target=True) == [] and changed(entropy_in_target=False) == []  # td3: none
    assert changed(algo="tqc", squash_correction="epsilon") == ["squash_correction epsilon"]
    assert changed(squash_correction="epsilon") == []  # td3's actor has no log pi


def test_soft_learners_leave_the_entropy_bonus_out_of_the_target_only_where_episodes_end_on_success():
    """A reached goal ends such an episode, and with it the bonus: in the target the bonus pays for not
    reaching it (herkit's TQC on PointMaze: Q near 15 against returns in [0, 1], 0.00 at every test)."""
    maze = env("PointMaze_UMaze-v3", 300, (0.0, 1.0), ends_on_success=True)
    for algo in ("sac", "tqc"):
        config = make_config({"env_id": maze.env_id, "algo": algo})
        assert resolve(config, maze).agent.entropy_in_target is False
        for spec in (env(maze.env_id, 300, (0.0, 1.0)), env("FetchPush-v4", 50), 50):  # no end on success
            assert resolve(config, spec).agent.entropy_in_target is True
        for asked in (True, False):
            settings = {"env_id": maze.env_id, "algo": algo, "entropy_in_target": asked}
            assert resolve(make_config(settings), maze).agent.entropy_in_target is asked
    assert resolve(make_config({"env_id": maze.env_id}), maze).agent.entropy_in_target is True  # td3: no bonus
    fetch = resolve(make_config({"env_id": "FetchPush-v4", "algo": "tqc"}), env("FetchPush-v4", 50))
    assert "false on an env that ends its episodes on success" in describe(fetch)
    # a run saved before the setting existed had the bonus in its target, whatever its env
    saved = resolve(make_config({"env_id": maze.env_id, "algo": "tqc"}), maze).to_dict()
    assert from_dict(saved).agent.entropy_in_target is False  # saved with the key: kept
    del saved["agent"]["entropy_in_target"]
    old = from_dict(saved)
    assert old.resolved and old.agent.entropy_in_target is True

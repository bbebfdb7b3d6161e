"""Learning from demonstrations: losses, batch composition, recording, the file formats, errors."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from herkit.agents import losses
from herkit.agents.base import TensorBatch
from herkit.agents.td3 import DeterministicLearner as Learner
from herkit.cli import main
from herkit.core.config import ConfigError, make_config, resolve
from herkit.core.envs import EnvSpec, make_env, probe
from herkit.data import demos
from herkit.data.demos import DemoError
from herkit.data.episodes import EpisodeBatch
from tests.conftest import QUICK, column, run_herkit

REACH = EnvSpec("FetchReach-v4", 10, 3, 4, 1.0, 50)


def test_q_filter_mask_and_bc_loss_by_hand():
    q_demo = torch.tensor([1.0, -2.0, 0.5, 0.0])
    q_pi = torch.tensor([0.0, -1.0, 0.5, -0.1])
    mask = losses.q_filter_mask(q_demo, q_pi)
    assert mask.tolist() == [True, False, False, True]  # strict: a tie does not pass
    pi = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5, 0.5], [1.0, 0.0]])
    a = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 2.0]])
    # squared errors per row: 1, 2, 0.5, 5
    assert losses.bc_loss(pi, a, None).item() == pytest.approx(8.5)  # filter off: sum of all rows
    assert losses.bc_loss(pi, a, mask).item() == pytest.approx(6.0)  # rows 0 and 3


def demo_learner(q_filter=True, **kw):
    cfg = resolve(make_config({"hidden_size": 16, "dataset": "x", "q_filter": q_filter, **kw}), 50)
    return Learner(REACH, cfg.agent, torch.device("cpu"), seed=0, demos=cfg.demos), cfg


def demo_batch(n=16, n_demo=8):
    g = torch.Generator().manual_seed(0)
    is_demo = torch.zeros(n, dtype=torch.bool)
    is_demo[n - n_demo :] = True
    return TensorBatch(
        torch.randn(n, 13, generator=g),
        torch.randn(n, 13, generator=g),
        torch.rand(n, 4, generator=g) * 2 - 1,
        -torch.ones(n),
        is_demo,
    )


def bc_by_hand(ln, b, q_filter):
    """BC loss and filter share from the pure formulas, with the critic the actor step sees."""
    with torch.no_grad():
        pi = ln.actor(b.inputs)
        q_pi = ln.critic(b.inputs, pi)[0]
        q_demo = ln.critic(b.inputs[b.is_demo], b.action[b.is_demo])[0]
        mask = q_demo > q_pi[b.is_demo] if q_filter else torch.ones(int(b.is_demo.sum()), dtype=torch.bool)
        per_row = ((pi[b.is_demo] - b.action[b.is_demo]) ** 2).sum(-1)
    return per_row[mask].sum().item(), mask.float().mean().item()


@pytest.mark.parametrize("q_filter", [True, False])
def test_learner_bc_loss_matches_pure_formula(q_filter):
    ln, _ = demo_learner(q_filter, policy_delay=1, target_noise=0.0)
    twin, _ = demo_learner(q_filter, policy_delay=1, target_noise=0.0)  # same seed: same initial actor
    b = demo_batch()
    metrics = ln.update(b)  # critic step, then the actor step with BC
    twin.critic.load_state_dict(ln.critic.state_dict())  # the critic the actor step saw
    expected_bc, expected_share = bc_by_hand(twin, b, q_filter)
    assert metrics["demo/bc_loss"].item() == pytest.approx(expected_bc, rel=1e-5)
    assert metrics["demo/q_filter_pass"].item() == pytest.approx(expected_share)
    if not q_filter:
        assert expected_share == 1.0


def test_loss_weight_presets_and_errors():
    paper = resolve(make_config({"dataset": "x"}), 50).demos
    base = resolve(make_config({"dataset": "x", "loss_weights": "baselines"}), 50).demos
    assert (paper.rl_weight, paper.bc_weight) == (1.0, 1.0)
    assert (base.rl_weight, base.bc_weight) == (0.001, 0.0078)
    assert resolve(make_config({"dataset": "x", "bc_weight": 0.5}), 50).demos.bc_weight == 0.5
    with pytest.raises(ConfigError, match=r"demo_batch \(256\) must be smaller than batch_size \(256\)"):
        resolve(make_config({"dataset": "x", "demo_batch": 256}), 50)


def reach_batch(n=6, seed=0, env_id="FetchReach-v4"):
    """Real episodes from random actions; tests set their success flags themselves."""
    from herkit.runtime.rollout import EnvPool, run_episodes

    spec, _ = probe(env_id)
    rng = np.random.default_rng(seed)
    with EnvPool(env_id, n) as pool:
        batch = run_episodes(
            pool,
            spec,
            lambda o, g: rng.uniform(-1, 1, (o.shape[0], spec.action_dim)).astype(np.float32),
            seeds=list(range(seed, seed + n)),
        )
    return spec, batch


def test_recording_keeps_only_successful_episodes_checked_from_goals():
    spec, reward_fn = probe("FetchReach-v4")
    _, batch = reach_batch(8)
    # make some episodes successful by moving their goal onto the final achieved goal
    ep = {k: v.copy() for k, v in batch.episodes.items()}
    winners = np.array([True, False, True, True, False, False, True, False])
    ep["desired_goal"][winners] = ep["achieved_goal"][winners, -1:, :]
    final = np.linalg.norm(ep["achieved_goal"][:, -1] - ep["desired_goal"][:, -1], axis=-1)
    success = (final < 0.05).astype(np.float32)
    kept = demos.successful(EpisodeBatch(ep, success, batch.returns), spec.env_id, reward_fn, epoch=3)
    # independent check: every kept episode ends within the env's threshold of its goal
    threshold = make_env("FetchReach-v4").unwrapped.distance_threshold
    d = np.linalg.norm(kept.episodes["achieved_goal"][:, -1] - kept.episodes["desired_goal"][:, -1], axis=-1)
    assert kept.n_episodes == int(success.sum()) >= 4 and (d < threshold).all()
    assert (kept.epochs == 3).all()
    assert np.array_equal(
        kept.rewards, reward_fn(kept.episodes["achieved_goal"][:, 1:], kept.episodes["desired_goal"], None)
    )


def test_save_to_a_relative_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec, reward_fn = probe("FetchReach-v4")
    _, batch = reach_batch(2)
    d = demos.successful(EpisodeBatch(batch.episodes, np.ones(2, np.float32), batch.returns), spec.env_id, reward_fn)
    demos.save(d, Path("run") / "demos", spec)
    assert demos.load("run/demos").n_episodes == 2


def test_minari_round_trip_is_identical(tmp_path):
    spec, reward_fn = probe("FetchReach-v4")
    _, batch = reach_batch(4)
    all_success = EpisodeBatch(batch.episodes, np.ones(4, np.float32), batch.returns)
    d = demos.successful(all_success, spec.env_id, reward_fn, epoch=7)
    d = demos.DemoSet(d.env_id, d.episodes, d.rewards, d.success, d.epochs, {"algo": "td3", "source_run": "r"})
    demos.save(d, tmp_path / "set", spec)
    back = demos.load(str(tmp_path / "set"))
    for key in d.episodes:
        assert np.array_equal(back.episodes[key], d.episodes[key]), key
    assert np.array_equal(back.rewards, d.rewards) and np.array_equal(back.epochs, d.epochs)
    assert back.metadata["algo"] == "td3" and back.env_id == "FetchReach-v4"
    # the GoalEnv invariant on stored transitions
    assert np.array_equal(
        back.rewards, reward_fn(back.episodes["achieved_goal"][:, 1:], back.episodes["desired_goal"], None)
    )
    # readable by Minari itself
    import minari

    ds = minari.MinariDataset(tmp_path / "set")
    assert ds.total_episodes == 4 and ds.total_steps == 200


def test_demos_remember_their_env_kwargs_and_minari_can_read_a_module_env_id(tmp_path):
    import dataclasses

    import minari

    spec, reward_fn = probe("FetchReach-v4")
    _, batch = reach_batch(2)
    d = demos.successful(EpisodeBatch(batch.episodes, np.ones(2, np.float32), batch.returns), spec.env_id, reward_fn)
    dense = dataclasses.replace(spec, env_kwargs={"reward_type": "dense"})
    demos.save(d, tmp_path / "dense", dense)
    back = demos.load(str(tmp_path / "dense"))
    assert back.env_kwargs == {"reward_type": "dense"}
    demos.check(back, dense)  # the same kwargs: fine
    with pytest.raises(DemoError, match=r'with env kwargs \{"reward_type": "dense"\}, but this run makes it with \{\}'):
        demos.check(back, spec)
    own = dataclasses.replace(d, env_id="tests.goal_envs:PointGoal-v0")
    demos.save(own, tmp_path / "my.set", spec)
    assert minari.MinariDataset(tmp_path / "my.set").spec.dataset_id == "herkit/PointGoal/my-set-v0"


def test_batch_has_exactly_demo_batch_demo_rows_tagged_by_origin(tmp_path):
    """Tag demo data (obs[:, 0] = 777) and replay data differently; count rows by origin."""
    from herkit.runtime.trainer import Trainer

    spec, reward_fn = probe("FetchReach-v4")
    _, batch = reach_batch(4)
    ep = {k: v.copy() for k, v in batch.episodes.items()}
    ep["obs"][:, :, 0] = 777.0
    d = demos.successful(EpisodeBatch(ep, np.ones(4, np.float32), batch.returns), spec.env_id, reward_fn)
    demos.save(d, tmp_path / "demo", spec)
    cfg = make_config(
        {
            "demos": str(tmp_path / "demo"),
            "workers": 2,
            "batch_size": 64,
            "demo_batch": 24,
            "hidden_size": 16,
            "buffer_size": 5000,
        }
    )
    trainer = Trainer(cfg, tmp_path / "run", echo=lambda s: None)
    trainer.buffer.store(batch.episodes, np.random.default_rng(0))
    for _ in range(5):
        tr, is_demo = trainer.batches.sample()
        assert tr.obs.shape[0] == 128 and is_demo.sum() == 48  # per worker 24 of 64
        assert np.array_equal(tr.obs[:, 0] == 777.0, is_demo)  # the mask marks exactly the demo rows


def write_demo(tmp_path, env_id="FetchReach-v4", mutate=None, n=3):
    spec, reward_fn = probe(env_id)
    _, batch = reach_batch(n, env_id=env_id)
    d = demos.successful(EpisodeBatch(batch.episodes, np.ones(n, np.float32), batch.returns), env_id, reward_fn)
    if mutate:
        d = mutate(d)
    path = tmp_path / f"demo-{env_id}"
    demos.save(d, path, spec)
    return path


def train_error(capsys, *argv):
    code = main(["train", *QUICK, "--epochs", "1", *argv])
    return code, capsys.readouterr().err.strip()


def test_demos_for_another_env_are_refused(tmp_path, capsys):
    path = write_demo(tmp_path, "FetchPush-v4", n=2)
    code, err = train_error(capsys, "--demos", str(path), "--out", str(tmp_path / "r"))
    assert code == 2 and "recorded on FetchPush-v4, but this run trains on FetchReach-v4" in err


def test_demo_shapes_must_match(tmp_path, capsys):
    def shrink(d):
        ep = dict(d.episodes)
        ep["obs"] = ep["obs"][:, :, :8]
        return demos.DemoSet(d.env_id, ep, d.rewards, d.success, d.epochs, d.metadata)

    spec = REACH
    d = shrink(demos.empty(spec))
    with pytest.raises(DemoError, match="no episodes"):
        demos.check(d, spec)
    path = tmp_path / "bad"
    src = write_demo(tmp_path, n=2)
    loaded = shrink(demos.load(str(src)))
    with pytest.raises(DemoError, match=r"obs of shape \(51, 8\) per episode, but FetchReach-v4 needs \(51, 10\)"):
        demos.check(loaded, spec, source=str(path))


def test_nan_demo_names_the_episode(tmp_path, capsys):
    def poison(d):
        ep = {k: v.copy() for k, v in d.episodes.items()}
        ep["action"][2, 10, 1] = np.nan
        return demos.DemoSet(d.env_id, ep, d.rewards, d.success, d.epochs, d.metadata)

    path = write_demo(tmp_path, mutate=poison)
    code, err = train_error(capsys, "--demos", str(path), "--out", str(tmp_path / "r"))
    assert code == 2 and "episode 2 has NaN or inf in action" in err


def test_truncated_and_missing_demo_files(tmp_path, capsys):
    path = write_demo(tmp_path)
    data = path / "main_data.hdf5"
    data.write_bytes(data.read_bytes()[:2000])
    code, err = train_error(capsys, "--demos", str(path), "--out", str(tmp_path / "r"))
    assert code == 2 and "main_data.hdf5 does not match its checksum" in err and "\n" not in err
    (path / "herkit-checksums.json").unlink()  # a set from another tool: no checksums, the reader says why
    code, err = train_error(capsys, "--demos", str(path), "--out", str(tmp_path / "r1"))
    assert code == 2 and "cannot read demos" in err and "\n" not in err
    code, err = train_error(capsys, "--demos", str(tmp_path / "nothing"), "--out", str(tmp_path / "r2"))
    assert code == 2 and "no demo file or directory" in err


def test_demo_batch_larger_than_batch(tmp_path, capsys):
    code, err = train_error(capsys, "--demos", "x", "--demo-batch", "300", "--out", str(tmp_path / "r"))
    assert code == 2 and "demo_batch (300) must be smaller than batch_size (256)" in err


def baselines_npz(path, n=2, horizon=50):
    """A file in the layout of Baselines' fetch_data_generation.py (object arrays: needs pickle);
    the last episode ends unsuccessful, the others successful."""
    rng = np.random.default_rng(0)
    obs = [
        [
            {"observation": rng.normal(size=10), "achieved_goal": rng.normal(size=3), "desired_goal": np.zeros(3)}
            for _ in range(horizon + 1)
        ]
        for _ in range(n)
    ]
    acs = [[rng.uniform(-1, 1, 4) for _ in range(horizon)] for _ in range(n)]
    info = [[{"is_success": float(t == horizon - 1 and i < n - 1)} for t in range(horizon)] for i in range(n)]
    np.savez_compressed(
        path, obs=np.array(obs, dtype=object), acs=np.array(acs, dtype=object), info=np.array(info, dtype=object)
    )


def test_baselines_import_needs_allow_pickle(tmp_path, capsys):
    f = tmp_path / "data_fetch.npz"
    baselines_npz(f)
    assert main(["demos", "import", str(f), "--env", "FetchReach-v4", "-o", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "pickled Python objects" in err and "--allow-pickle" in err
    assert main(["demos", "import", str(f), "--env", "FetchReach-v4", "-o", str(tmp_path / "m"), "--allow-pickle"]) == 0
    capsys.readouterr()
    assert main(["demos", "info", str(tmp_path / "m"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 2 and info["transitions"] == 100 and info["success_share"] == 0.5  # read, not assumed


@pytest.mark.learning
def test_training_with_demos_logs_falling_bc_loss_and_filter_share(tmp_path):
    teacher = tmp_path / "teacher"
    r = run_herkit("train", "--env", "FetchReach-v4", "--epochs", "3", "--record-demos", "--out", str(teacher))
    assert r.returncode == 0, r.stderr
    info = run_herkit("demos", "info", str(teacher / "demos"), "--json")
    recorded = json.loads(info.stdout)
    assert recorded["episodes"] > 0 and recorded["success_share"] == 1.0
    student = tmp_path / "student"
    r = run_herkit(
        "train",
        "--env",
        "FetchReach-v4",
        "--epochs",
        "4",
        "--demos",
        str(teacher / "demos"),
        "--seed",
        "1",
        "--out",
        str(student),
    )
    assert r.returncode == 0, r.stderr
    bc, share = column(student, "demo/bc_loss"), column(student, "demo/q_filter_pass")
    assert bc[-1] < bc[0], bc
    assert all(0.0 <= s <= 1.0 for s in share)
    assert max(column(student, "test/success_rate")) >= 0.9


@pytest.mark.integration
def test_recorded_epochs_match_progress_csv(tmp_path):
    run = tmp_path / "run"
    r = run_herkit(
        "train", "--env", "FetchReach-v4", "--epochs", "2", "--record-demos", "--threads", "1", "--out", str(run)
    )
    assert r.returncode == 0, r.stderr
    recorded = demos.load(str(run / "demos"))
    counts = {int(e): int(n) for e, n in zip(column(run, "epoch"), column(run, "demos/recorded"))}
    assert set(recorded.epochs.tolist()) <= {1, 2}
    assert counts[2] == recorded.n_episodes and counts[1] == int((recorded.epochs == 1).sum())


@pytest.mark.integration
def test_demos_record_keeps_successes_of_a_runs_policy_with_where_they_came_from(tmp_path):
    run = tmp_path / "run"
    easy = '{"distance_threshold": 5.0}'  # every state is within reach: every episode succeeds
    r = run_herkit("train", "--env", "tests.goal_envs:PointGoal-v0", "--env-kwargs", easy, "--epochs", "1",
                   "--cycles", "1", "--batches-per-cycle", "2", "--hidden-size", "16", "--no-clip-return",
                   "--out", str(run))  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = tmp_path / "demos"
    r = run_herkit("demos", "record", str(run), "--episodes", "7", "--checkpoint", "latest", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "recorded 7 successful episodes in 7 attempts" in r.stdout  # one round of 7 envs
    recorded = demos.load(str(out))
    assert recorded.n_episodes == 7 and recorded.env_id == "tests.goal_envs:PointGoal-v0"
    assert recorded.metadata["source_checkpoint"].endswith("latest.pt") and set(recorded.epochs.tolist()) == {1}
    bad = run_herkit("demos", "record", str(run), "--episodes", "0")
    assert bad.returncode == 2 and "--episodes must be > 0" in bad.stderr

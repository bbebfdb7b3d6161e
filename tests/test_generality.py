"""The generality benchmark (herkit.lab.generality) and the experiment specs."""

import json
import tomllib
from pathlib import Path

import pytest

from herkit.lab import generality, sweep
from herkit.lab.generality import SpecError, load_spec, median_or_never, summarise_run

ROOT = Path(__file__).resolve().parents[1]


def curve(*points):
    return [{"env_steps": s, "wall_s": w, "success": x} for s, w, x in points]


def test_a_run_reaches_a_level_at_its_first_test_point_at_or_above_it():
    run = summarise_run(curve((1000, 10, 0.2), (2000, 25, 0.5), (3000, 40, 0.95), (4000, 50, 0.85)))
    assert (run["steps_0.5"], run["wall_0.5"], run["steps_0.9"], run["wall_0.9"]) == (2000, 25, 3000, 40)
    assert run["final"] == 0.85 and run["last3"] == pytest.approx((0.5 + 0.95 + 0.85) / 3)
    never = summarise_run(curve((1000, 10, 0.1), (2000, 20, 0.89)))
    assert never["steps_0.9"] is None and never["wall_0.9"] is None and never["steps_0.5"] == 2000


def test_the_median_over_seeds_counts_a_seed_that_never_got_there_as_the_latest():
    assert median_or_never([5000, None, 10000]) == 10000
    assert median_or_never([None, 5000, None]) is None  # most seeds never did
    assert median_or_never([5000, 10000]) == 7500 and median_or_never([5000, None]) is None
    assert median_or_never([3, 1, 2]) == 2


def test_a_spec_that_cannot_run_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[envs.a]\nid = "PointGoal-v0"\nsteps = 10\n[learners.x]\nkind = "sb4"\n')
    with pytest.raises(SpecError, match="learners.x.kind must be herkit, sb3-td3, sb3-tqc; got 'sb4'"):
        load_spec(bad)
    bad.write_text('[envs.a]\nid = "PointGoal-v0"\n[learners.x]\nkind = "herkit"\n')
    with pytest.raises(SpecError, match="envs.a needs id and steps"):
        load_spec(bad)
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "missing.toml")
    assert generality.main([str(bad), "-o", str(tmp_path / "out")]) == 2
    good = ROOT / "experiments" / "generality.toml"
    assert generality.main([str(good), "-o", str(tmp_path / "none"), "--no-train"]) == 2  # was a traceback
    assert not (tmp_path / "none").exists()
    bad.write_text('[envs.a]\nid = "PointGoal-v0"\nsteps = 10\n[learners.x]\nkind = "herkit"\nseed = 4\ncycles = 2\n')
    with pytest.raises(SpecError, match="learners.x sets cycles, seed, which the benchmark sets"):
        load_spec(bad)


def test_herkit_is_tested_every_eval_every_env_steps_or_the_spec_is_refused():
    spec = {"eval_every": 2000, "test_episodes": 20}
    point = {"id": "tests.goal_envs:PointMass-v0", "steps": 10000}
    assert generality.herkit_schedule(point, {"workers": 1}, spec) == {"cycles": 20, "test_rollouts": 20}
    assert generality.herkit_schedule(point, {"workers": 4}, spec) == {"cycles": 5, "test_rollouts": 5}
    # each condition alone: 3 workers divide 24 test episodes but a cycle is 300 steps (2000 % 300);
    # 5 workers make a 500-step cycle (2000 % 500 == 0) but do not divide 22 test episodes
    with pytest.raises(SpecError, match="eval_every 2000 must be a multiple of a cycle's 300 env steps"):
        generality.herkit_schedule(point, {"workers": 3}, {**spec, "test_episodes": 24})
    with pytest.raises(SpecError, match="test_episodes 22 of the 5 workers"):
        generality.herkit_schedule(point, {"workers": 5}, {**spec, "test_episodes": 22})
    assert generality.herkit_schedule(point, {"workers": 5}, spec) == {"cycles": 4, "test_rollouts": 4}
    flip = {"id": "tests.goal_envs:BitFlip-v0", "steps": 10240, "eval_every": 2048}
    assert generality.herkit_schedule(flip, {}, spec) == {"cycles": 64, "test_rollouts": 20}  # 1 worker off Fetch


def test_every_experiment_spec_in_the_repository_loads():
    specs = sorted((ROOT / "experiments").glob("*.toml"))
    sweeps = [p for p in specs if "sweep" in tomllib.loads(p.read_text())]
    assert len(sweeps) >= 10
    for path in sweeps:
        assert sweep.load(path, log=lambda _: None).runs, path
    loaded = load_spec(ROOT / "experiments" / "generality.toml")
    assert set(loaded["envs"]) >= {"PointMass", "BitFlip"} and loaded["seeds"] == [1, 2, 3]


@pytest.mark.integration
def test_a_small_benchmark_runs_herkit_and_sb3_writes_their_curves_and_skips_them_the_second_time(
    tmp_path, monkeypatch
):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        "[benchmark]\nseeds = [1]\neval_every = 80\ntest_episodes = 2\n"
        '[envs.Point]\nid = "tests.goal_envs:PointGoal-v0"\nsteps = 240\n'
        '[learners.hk]\nkind = "herkit"\nworkers = 1\nbatches_per_cycle = 2\nhidden_size = 16\n'
        '[learners.sb3]\nkind = "sb3-td3"\ngradient_steps = 2\nbatch_size = 32\npolicy_kwargs = {net_arch = [16]}\n'
    )
    monkeypatch.chdir(ROOT)  # tests.goal_envs imports from the repository root, as for herkit train
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))  # where SB3's default logger makes its folder (each run a process)
    out = tmp_path / "out"
    assert generality.main([str(spec), "-o", str(out)]) == 0
    assert not list(scratch.glob("SB3-*")), "SB3 left a log folder behind"
    herkit_curve = generality.read_curve(out / "runs/Point/hk/s1/curve.csv")
    # tested as SB3 is: an epoch of eval_every = 80 env steps (2 cycles of 2 episodes of 20 steps), 2 episodes
    assert [r["env_steps"] for r in herkit_curve] == [80, 160, 240]
    assert all(r["success"] in (0.0, 0.5, 1.0) for r in herkit_curve)
    assert (out / "runs/Point/hk/s1/policy.pt").exists() and (out / "runs/Point/hk/s1/config.json").exists()
    config = json.loads((out / "runs/Point/hk/s1/config.json").read_text())["config"]
    assert (config["train"]["cycles"], config["train"]["test_rollouts"]) == (2, 2)
    assert config["train"]["workers"] == 1 and config["agent"]["target_update"] == "actor_step"
    sb3_curve = generality.read_curve(out / "runs/Point/sb3/s1/curve.csv")
    assert [r["env_steps"] for r in sb3_curve] == [80, 160, 240]
    table = json.loads((out / "generality.json").read_text())
    assert set(table) == {"Point/hk", "Point/sb3"} and table["Point/hk"]["runs"]["1"]["steps"] == 240
    assert "| Point | hk | 1 |" in (out / "generality.txt").read_text() and (out / "generality.png").exists()
    before = (out / "runs/Point/hk/s1/curve.csv").stat().st_mtime_ns
    assert generality.main([str(spec), "-o", str(out)]) == 0  # finished runs are skipped
    assert (out / "runs/Point/hk/s1/curve.csv").stat().st_mtime_ns == before


def test_the_table_gives_each_cell_from_its_seeds_median_and_the_curves_round_trip(tmp_path):
    spec = {"envs": {"E": {}}, "learners": {"L": {}}, "seeds": [1, 2, 3]}
    curves = {
        1: curve((1000, 10, 0.1), (2000, 20, 0.2), (3000, 30, 0.2)),  # never 0.5
        2: curve((1000, 12, 0.6), (2000, 24, 0.95), (3000, 36, 1.0)),
        3: curve((1000, 11, 0.5), (2000, 22, 0.7), (3000, 33, 0.9)),
    }
    for seed, points in curves.items():
        path = generality.run_dir(tmp_path, "E", "L", seed) / "curve.csv"
        path.parent.mkdir(parents=True)
        generality.write_curve(path, points)
        assert generality.read_curve(path) == points
    entry = generality.summarise(spec, tmp_path)["E/L"]
    assert (entry["runs"][2]["steps"], entry["runs"][2]["wall"]) == (3000, 36)  # the last test point
    median = entry["median"]
    # 0.5 at 1000 / 1000 / never (12 s and 11 s): the middle seed is at 1000 steps and, by wall, 12 s
    assert (median["steps_0.5"], median["wall_0.5"]) == (1000, 12)
    assert (median["steps_0.9"], median["wall_0.9"]) == (3000, 33)  # 2000, 3000, never: 3000, 33 s
    assert median["final"] == 0.9 and median["last3"] == pytest.approx(0.7)  # medians, not means (.7, .7)
    row = "| E | L | 3 | 1k | 3k | 12 | 33 | 0.90 | 0.70 | s1 never 0.20, s2 2k 1.00, s3 3k 0.90 |"
    assert row in generality.render(generality.summarise(spec, tmp_path))


def test_a_spec_without_a_benchmark_table_gets_three_seeds_tests_every_5000_steps_on_20_episodes(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[envs.E]\nid = "X-v0"\nsteps = 10\n[learners.L]\nkind = "herkit"\n')
    spec = load_spec(path)
    assert (spec["seeds"], spec["eval_every"], spec["test_episodes"]) == ([1, 2, 3], 5000, 20)
    assert generality.eval_every({"eval_every": 400}, spec) == 400 and generality.eval_every({}, spec) == 5000


@pytest.mark.parametrize(("budget", "kept"), [(4000, [2000, 4000]), (1000, [2000])])
def test_one_herkit_run_trains_with_the_learners_settings_and_keeps_the_test_points_within_the_budget(
    tmp_path, monkeypatch, budget, kept
):
    """run_one on a herkit learner: herkit.train gets the learner's settings (not its kind or title) and the
    schedule that tests it every eval_every steps; the curve keeps the test points up to the budget itself
    (the first one always), and run.json names the run."""
    import types

    import herkit
    from herkit.runtime import policies

    calls = []

    def train(env_id, out, **kwargs):
        calls.append((env_id, kwargs))
        out.mkdir(parents=True)
        (out / "config.json").write_text("{}")
        (out / "progress.csv").write_text("epoch\n")
        rows = [{"env_steps": s, "wall_s": s / 100, "test/success_rate": s / 10_000} for s in (2000, 4000, 6000)]
        return types.SimpleNamespace(rows=rows)

    monkeypatch.setattr(herkit, "train", train)
    monkeypatch.setattr(policies, "export_policy", lambda run, which, to: Path(to).write_bytes(b"policy"))
    spec = {
        "envs": {
            "P": {"id": "tests.goal_envs:PointMass-v0", "steps": budget, "eval_every": 2000, "kwargs": {"dims": 3}}
        },
        "learners": {
            "L": {"kind": "herkit", "title": "a title", "algo": "td3", "workers": 1, "polyak": 0.9, "action_l2": 0.1}
        },
        "seeds": [1],
        "test_episodes": 20,
        "eval_every": 2000,
    }
    generality.run_one(spec, "P", "L", 7, tmp_path)
    [(env_id, kwargs)] = calls
    assert env_id == "tests.goal_envs:PointMass-v0"
    schedule = {"cycles", "test_rollouts", "out", "epochs", "verbose", "callback"}
    assert {k: v for k, v in kwargs.items() if k not in schedule} == {
        "algo": "td3",
        "workers": 1,
        "polyak": 0.9,
        "action_l2": 0.1,
        "seed": 7,
        "threads": 1,
        "env_kwargs": {"dims": 3},
    }
    # PointMass: 50-step episodes, 2 a cycle with one worker: 2000 steps an epoch is 20 cycles
    assert (kwargs["cycles"], kwargs["test_rollouts"]) == (20, 20)
    assert kwargs["callback"]({"env_steps": budget - 1}, None) and not kwargs["callback"]({"env_steps": budget}, None)
    where = generality.run_dir(tmp_path, "P", "L", 7)
    assert [p["env_steps"] for p in generality.read_curve(where / "curve.csv")] == kept  # the first one always
    meta = json.loads((where / "run.json").read_text())
    assert (meta["seed"], meta["learner"]["polyak"], meta["env"]["steps"]) == (7, 0.9, budget)
    assert (where / "policy.pt").read_bytes() == b"policy" and (where / "progress.csv").exists()
    assert not (where / "run").exists()  # the scratch run directory is gone


def test_the_figures_median_takes_each_seed_at_its_last_test_so_far_on_a_common_grid():
    # herkit on an env that ends on success: test points at 9k / 21k / 30k; SB3 at every 10k
    herkit = curve((9000, 1, 0.2), (21000, 2, 0.6), (30000, 3, 0.9))
    sb3 = curve((10000, 1, 0.0), (20000, 2, 1.0), (30000, 3, 1.0))
    late = curve((12000, 1, 0.4), (19000, 2, 0.8))  # first tested after 10k, last more than 10k before 30k
    assert generality.success_at(herkit, 20000) == 0.2 and generality.success_at(herkit, 8000) is None
    assert generality.median_curve([herkit, sb3], 10000, 3) == [(10000, 0.1), (20000, 0.6), (30000, 0.95)]
    # 10k: late not tested yet; 30k: late's last test (19k) is more than one interval back
    assert generality.median_curve([herkit, late], 10000, 3) == [(20000, 0.5)]
    assert generality.median_curve([], 10000, 3) == []  # no seeds, no line


def test_the_figures_lines_name_learners_and_envs_of_the_spec_or_are_one_line_a_learner(tmp_path):
    head = '[envs.a]\nid = "PointGoal-v0"\nsteps = 10\n[envs.b]\nid = "PointGoal-v0"\nsteps = 10\n'
    head += '[learners.x]\nkind = "herkit"\n[learners.y]\nkind = "sb3-td3"\n'
    spec = tmp_path / "spec.toml"
    spec.write_text(head)
    assert [(line["label"], line["learner"]) for line in load_spec(spec)["figure"]] == [("x", "x"), ("y", "y")]
    spec.write_text(head + '[figure]\nlines = [{label = "herkit", learner = "x", envs = {b = "y"}}]\n')
    assert load_spec(spec)["figure"] == [{"label": "herkit", "learner": "x", "envs": {"b": "y"}}]
    spec.write_text(head + '[figure]\nlines = [{label = "herkit", learner = "x", envs = {c = "z"}}]\n')
    with pytest.raises(SpecError, match=r"figure.lines\[0\] names what the spec has not: c, z"):
        load_spec(spec)
    spec.write_text(head + '[figure]\nlines = [{learner = "x"}]\n')
    with pytest.raises(SpecError, match=r"figure.lines\[0\] needs a label and a learner"):
        load_spec(spec)


def test_bitflip_with_the_state_twice_is_bitflip_with_its_bits_twice_in_the_observation():
    # the input SB3's MultiInputPolicy builds on BitFlip (achieved goal, desired goal, observation),
    # as an env herkit can run: same episodes, same rewards, the observation [bits, bits]
    import gymnasium as gym
    import numpy as np

    plain, twice = gym.make("tests.goal_envs:BitFlip-v0"), gym.make("tests.goal_envs:BitFlipStateTwice-v0")
    a, _ = plain.reset(seed=4)
    b, _ = twice.reset(seed=4)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (16, 8)).astype(np.float32)
    for action in actions:
        assert np.array_equal(b["observation"], np.concatenate([a["observation"], a["observation"]]))
        assert np.array_equal(a["desired_goal"], b["desired_goal"])
        assert np.array_equal(a["achieved_goal"], b["achieved_goal"])
        a, reward_a, *_ = plain.step(action)
        b, reward_b, *_ = twice.step(action)
        assert reward_a == reward_b
    assert twice.observation_space["observation"].shape == (16,)

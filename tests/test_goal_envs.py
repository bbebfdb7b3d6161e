"""A user's own goal env through the CLI: Gymnasium's MODULE:ID syntax, env kwargs, and the errors."""

import json
import shlex
from pathlib import Path

import pytest

from herkit.cli import main
from herkit.core.config import ConfigError, describe, load_file, make_config, resolve
from herkit.core.envs import EnvError, make_env, probe
from herkit.lab import sweep
from tests.conftest import run_herkit

SMALL = ("--cycles", "2", "--batches-per-cycle", "5", "--test-rollouts", "2", "--hidden-size", "32",
         "--buffer-size", "5000", "--device", "cpu", "--threads", "1")  # fmt: skip
POINT = "tests.goal_envs:PointGoal-v0"


def test_module_syntax_imports_the_module_and_makes_its_env_with_kwargs():
    spec, reward_fn = probe(POINT, {"distance_threshold": 0.5})
    assert spec.env_id == POINT and (spec.obs_dim, spec.goal_dim, spec.action_dim, spec.horizon) == (2, 2, 2, 20)
    assert spec.env_kwargs == {"distance_threshold": 0.5}
    env = make_env(POINT, {"distance_threshold": 0.5})
    assert env.unwrapped.distance_threshold == 0.5
    assert reward_fn([[0.0, 0.0]], [[0.3, 0.0]], None).tolist() == [0.0]  # within 0.5: the kwargs took


@pytest.mark.parametrize(
    "env_id, kwargs, message",
    [
        ("nosuchpackage:Env-v0", None, "cannot import module 'nosuchpackage' for env 'nosuchpackage:Env-v0'"),
        ("tests.goal_envs:Nope-v0", None, "module 'tests.goal_envs' does not register 'Nope-v0' (it registers"),
        (POINT, {"bogus": 1}, 'cannot make tests.goal_envs:PointGoal-v0 with env kwargs {"bogus": 1}: TypeError'),
        ("tests.goal_envs:NotAGoal-v0", None, "is not a goal env"),
        (POINT, {"success_key": None}, "does not say when its goal is reached: herkit needs info['is_success']"),
        (POINT, {"vectorised": False}, "compute_reward must be vectorised: for goals of shape (2, 2) it returned"),
        # kwargs gym.make takes but the env cannot use: it fails on its first reset or step
        (POINT, {"speed": "fast"}, 'with env kwargs {"speed": "fast"} failed when first reset and stepped'),
        ("tests.goal_envs:WrongKeys-v0", None, "WrongKeys-v0 failed when first reset and stepped: AssertionError"),
        ("tests.broken_env_module:Any-v0", None, "RuntimeError: boom at import"),
    ],
)
def test_bad_envs_are_env_errors(env_id, kwargs, message):
    with pytest.raises(EnvError) as info:
        probe(env_id, kwargs)
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "nosuchpackage:Env-v0"], "cannot import module 'nosuchpackage'"),
        (["--env", "tests.goal_envs:Nope-v0"], "does not register 'Nope-v0'"),
        (["--env", POINT, "--env-kwargs", '{"bogus": 1}'], "TypeError"),
        (["--env", POINT, "--env-kwargs", "{nope"], "env_kwargs must be a JSON object"),
        (["--env", POINT, "--env-kwargs", "[1, 2]"], "env_kwargs must be a table of settings"),
        (["--env", "tests.goal_envs:NotAGoal-v0"], "is not a goal env"),
        (["--env", POINT, "--env-kwargs", '{"success_key": null}'], "its info has distance"),
        (["--env", POINT, "--env-kwargs", '{"speed": "fast"}'], "failed when first reset and stepped"),
        (["--env", "tests.goal_envs:WrongKeys-v0"], "WrongKeys-v0"),
        (["--env", "tests.broken_env_module:Any-v0"], "boom at import"),
        (["--env", POINT, "--preset", "fast-pnp"], "prioritization energy reads the object's 3-D position"),
    ],
)
def test_bad_env_input_is_one_line_and_exit_2(capsys, tmp_path, argv, message):
    code = main(["train", *argv, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("herkit: error: ") and message in err and "\n" not in err
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_env_kwargs_in_toml_tables_and_describe_round_trip(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        f'[env]\nenv_id = "{POINT}"\n[env.kwargs]\ndistance_threshold = 0.3\nname = "x"\npath = \'C:\\a "b"\'\n'
    )
    config = make_config(load_file(path))
    assert config.env.env_kwargs == {"distance_threshold": 0.3, "name": "x", "path": 'C:\\a "b"'}
    resolved = resolve(config, 20)
    again = tmp_path / "again.toml"
    again.write_text(describe(resolved))
    assert resolve(make_config(load_file(again)), 20) == resolved
    with pytest.raises(ConfigError, match="env_kwargs must be a table"):
        make_config({"env_kwargs": 3})


def test_a_sweep_over_a_module_env_gets_a_plain_directory_name(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(f'[sweep]\nenvs = ["{POINT}"]\nout = "{tmp_path / "out"}"\n[variants.a]\n')
    (run,) = sweep.load(spec).runs
    assert run.out == tmp_path / "out" / "tests.goal_envs_PointGoal-v0" / "a" / "s0"  # no ':' (Windows, shells)
    assert run.env_id == POINT and run.settings["env_id"] == POINT
    clash = tmp_path / "c.toml"
    clash.write_text(f'[sweep]\nenvs = ["{POINT}", "tests.goal_envs_PointGoal-v0"]\n[variants.a]\n')
    with pytest.raises(sweep.SweepError, match="would share the run directory tests.goal_envs_PointGoal-v0"):
        sweep.load(clash)


@pytest.mark.integration
def test_the_readme_example_env_trains_and_evaluates_as_documented(tmp_path):
    """The README's own-env example, as a user copies it: its command, run where the file is."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = readme.split("```python\n# mygoals.py")[1].split("```")[0]
    (tmp_path / "mygoals.py").write_text("# mygoals.py" + code)
    command = code.splitlines()[0].split("train with: ")[1]
    assert command == "herkit train --env mygoals:Point-v0 --env-kwargs '{\"speed\": 0.3}'"
    r = run_herkit(*shlex.split(command)[1:], *SMALL, "--epochs", "1", "--out", "run", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr, r.stderr  # no Gymnasium checker warning either
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["config"]["env"]["env_id"] == "mygoals:Point-v0" and meta["env_spec"]["ends_on_success"] is True
    assert meta["env_spec"]["env_kwargs"] == {"speed": 0.3} and meta["env_spec"]["reward_range"] == [-1.0, 0.0]
    ev = run_herkit("eval", "run", "--episodes", "4", "--json", cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert json.loads(ev.stdout)["episodes"] == 4


@pytest.mark.integration
def test_own_env_trains_resumes_and_evaluates_with_its_kwargs(tmp_path):
    run = tmp_path / "run"
    kwargs = '{"distance_threshold": 5.0}'  # every state is within 5 of the goal: success 1.0, with the kwargs
    r = run_herkit(
        "train",
        "--env",
        POINT,
        "--env-kwargs",
        kwargs,
        "--no-clip-return",  # no unreached goal to read the reward range off
        *SMALL,
        "--epochs",
        "1",
        "--out",
        str(run),
        "--rollout-processes",
        "1",
    )  # fmt: skip  (the module is imported in the env process too)
    assert r.returncode == 0, r.stderr
    meta = json.loads((run / "config.json").read_text())
    assert meta["config"]["env"] == {
        "env_id": POINT,
        "env_kwargs": {"distance_threshold": 5.0},
        "fetch_fast_obs": True,
    }
    assert meta["env_spec"]["env_kwargs"] == {"distance_threshold": 5.0}
    r = run_herkit("train", "--resume", str(run), "--epochs", "2")
    assert r.returncode == 0, r.stderr
    rows = (run / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert [float(row.split(",")[header.index("test/success_rate")]) for row in rows[1:]] == [1.0, 1.0]
    ev = run_herkit("eval", str(run), "--episodes", "4", "--json")
    assert ev.returncode == 0, ev.stderr
    result = json.loads(ev.stdout)  # at the default threshold (0.1) a 2-epoch policy would not be at 1.0
    assert result["env_id"] == POINT and result["success_rate"] == 1.0


def toward_goal(obs, goal):
    """A scripted policy: straight at the goal (episodes then end on success within a few steps)."""
    import numpy as np

    step = goal - obs
    return np.clip(step / 0.3, -1, 1).astype(np.float32)


@pytest.mark.parametrize("processes", [0, 2])
def test_episodes_that_end_on_success_keep_their_own_length(processes):
    import numpy as np

    from herkit.runtime.rollout import EnvPool, run_episodes

    env_id = "tests.goal_envs:PointGoalEndsOnSuccess-v0"
    spec, reward_fn = probe(env_id)
    with EnvPool(env_id, 4, processes=processes) as pool:
        batch = run_episodes(pool, spec, toward_goal, [1, 2, 3, 4])
    ep, lengths = batch.episodes, batch.episodes["lengths"]
    assert (lengths < spec.horizon).all() and ep["terminated"].all() and (batch.success == 1.0).all()
    assert np.array_equal(batch.returns, -(lengths - 1).astype(np.float32))  # -1 per step before the last
    for i, n in enumerate(lengths):
        # the last real transition reaches the goal; the rows after the end repeat the last observation
        assert reward_fn(ep["achieved_goal"][i, n], ep["desired_goal"][i, n - 1], None) == 0.0
        assert reward_fn(ep["achieved_goal"][i, n - 1], ep["desired_goal"][i, n - 1], None) == -1.0
        assert (ep["obs"][i, n:] == ep["obs"][i, n]).all()
    with EnvPool(POINT, 2) as pool:  # the same env without termination runs to the time limit
        full = run_episodes(pool, spec, toward_goal, [1, 2])
    assert (full.episodes["lengths"] == spec.horizon).all() and not full.episodes["terminated"].any()
    with EnvPool(POINT, 2, kwargs={"terminate_at_step": 20}) as pool:  # terminated exactly at the limit
        at_limit = run_episodes(pool, spec, lambda o, g: np.zeros((len(o), 2), np.float32), [1, 2])
    assert (at_limit.episodes["lengths"] == 20).all() and at_limit.episodes["terminated"].all()


@pytest.mark.parametrize("key", ["is_success", "success"])
def test_success_is_read_from_either_info_key(key):
    """Fetch and the Shadow Hand say info['is_success'], gymnasium-robotics' mazes info['success']: both
    count (reading only 'is_success' gave a PointMaze run 0.0 success at every epoch)."""
    import numpy as np

    from herkit.core.spec import success_of
    from herkit.runtime.rollout import EnvPool, run_episodes

    spec, _ = probe(POINT, {"success_key": key})
    with EnvPool(POINT, 3, kwargs={"success_key": key}) as pool:
        reached = run_episodes(pool, spec, toward_goal, [1, 2, 3])
        stayed = run_episodes(pool, spec, lambda o, g: np.zeros((len(o), 2), np.float32), [1, 2, 3])
    assert reached.success.tolist() == [1.0, 1.0, 1.0] and stayed.success.tolist() == [0.0, 0.0, 0.0]
    assert (success_of({key: True}), success_of({key: 0.0}), success_of({})) == (1.0, 0.0, 0.0)


def test_reward_range_is_read_off_the_env():
    assert probe("FetchReach-v4")[0].reward_range == (-1.0, 0.0)
    assert probe(POINT)[0].reward_range == (-1.0, 0.0)
    assert probe("PointMaze_UMaze-v3", {"continuing_task": False})[0].reward_range == (0.0, 1.0)
    pays = probe("tests.goal_envs:PointGoalPaysOnSuccess-v0")[0]  # PointMaze's rewards on the point env
    assert pays.reward_range == (0.0, 1.0) and pays.ends_on_success


def test_an_env_ends_on_success_when_its_compute_terminated_says_so():
    assert probe("PointMaze_UMaze-v3", {"continuing_task": False})[0].ends_on_success
    assert not probe("PointMaze_UMaze-v3", {"continuing_task": True})[0].ends_on_success
    assert not probe("FetchReach-v4")[0].ends_on_success  # Fetch: never terminates, Baselines' targets
    assert probe("tests.goal_envs:PointGoalEndsOnSuccess-v0")[0].ends_on_success
    assert not probe(POINT, {"terminate_at_step": 7})[0].ends_on_success  # ends, but not on success

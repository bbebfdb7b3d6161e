"""The Python API a user trains with: herkit.train / herkit.resume, a learner of one's own through the
registry, env factories, the per-epoch callback, Ctrl-C, and the notebook under docs/ run in a kernel."""

import json
import signal
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import herkit
from herkit.agents import losses
from herkit.agents.base import LearnerBase, TensorBatch, frozen
from herkit.core import registry
from tests.conftest import QUICK, epoch_line, popen, rows, run_herkit, wait_for_line
from tests.goal_envs import make_point_goal

ROOT = Path(__file__).resolve().parents[1]
# QUICK as keywords: a tiny FetchReach run
TINY = dict(cycles=2, batches_per_cycle=5, test_rollouts=2, hidden_size=32, buffer_size=5000, device="cpu", threads=1)


class HuberDDPG(LearnerBase):
    """A learner of a user's own: DDPG with a Huber critic loss, and a metric of its own. Nothing in
    herkit knows it; the registry entry below is all it takes."""

    def update(self, batch: TensorBatch) -> dict[str, torch.Tensor]:
        assert self.actor_target is not None
        with torch.no_grad():
            next_q = self.critic_target(batch.next_inputs, self.actor_target(batch.next_inputs))
        target = losses.critic_target(batch.reward, next_q, self.gamma, self.clip_range, batch.terminal)
        q = self.critic(batch.inputs, batch.action)
        critic_loss = torch.nn.functional.huber_loss(q, target.unsqueeze(0).expand_as(q))
        self._step(self.critic_opt, critic_loss, [*self.critic.parameters()])
        with frozen(self.critic):
            action = self.actor(batch.inputs)
            actor_loss = losses.actor_loss(self.critic.q1(batch.inputs, action), action, self.spec.max_action, 1.0)
        self._step(self.actor_opt, actor_loss, [*self.actor.parameters()])
        self.actor_stepped()
        self.updates += 1
        huber_share = ((q.detach() - target).abs() > 1.0).float().mean()
        return {"loss/critic": critic_loss.detach(), "q/mean": q.detach()[0].mean(), "loss/actor": actor_loss.detach(),
                "huber/linear_share": huber_share}  # fmt: skip


HUBER = registry.Algo(
    "huber-ddpg", "HuberDDPG", "DDPG with a Huber critic loss (a test's own learner)", HuberDDPG,
    defaults={name: registry.get("ddpg").defaults[name] for name in registry.PER_ALGO},
    metrics=("huber/linear_share",), critics=(1,),
)  # fmt: skip
registry.register(HUBER, replace=True)


@pytest.mark.integration
def test_a_learner_of_ones_own_trains_through_the_public_api_with_nothing_changed_in_herkit(tmp_path, capsys):
    run = herkit.train("FetchReach-v4", algo="huber-ddpg", epochs=1, out=tmp_path / "run", **TINY)
    assert "HuberDDPG+HER on FetchReach-v4" in capsys.readouterr().out  # its title, from its entry
    assert len(run.rows) == 1 and run.rows[0]["updates"] == 2 * 5  # 2 cycles of 5 of its updates
    assert 0.0 <= run.rows[0]["huber/linear_share"] <= 1.0  # its own metric, logged because its entry names it
    assert "huber/linear_share" in rows(run.path)[0]
    saved = json.loads((run.path / "config.json").read_text())["config"]["agent"]
    assert (saved["algo"], saved["n_critics"], saved["target_noise"]) == ("huber-ddpg", 1, 0.0)  # its defaults
    assert run.policy({"observation": np.zeros(10), "desired_goal": np.zeros(3)}).shape == (4,)  # its actor acts
    with pytest.raises(herkit.core.config.ConfigError, match="n_critics must be 1 for huber-ddpg"):
        herkit.train("FetchReach-v4", algo="huber-ddpg", n_critics=2, epochs=0, out=tmp_path / "bad", **TINY)


@pytest.mark.integration
def test_train_and_resume_return_the_run_and_equal_the_cli(tmp_path):
    cli = run_herkit("train", *QUICK, "--epochs", "2", "--seed", "5", "--out", str(tmp_path / "cli"))
    assert cli.returncode == 0, cli.stderr
    first = herkit.train("FetchReach-v4", epochs=1, seed=5, out=tmp_path / "api", verbose=False, **TINY)
    assert first.path == tmp_path / "api" and len(first.rows) == 1
    assert first.config.train.epochs == 1 and first.policy.env_id == "FetchReach-v4"
    again = herkit.resume(tmp_path / "api", epochs=2, verbose=False)
    assert [r["epoch"] for r in again.rows] == [1, 2]
    assert rows(tmp_path / "api") == rows(tmp_path / "cli")  # the same numbers through either door
    with pytest.raises(herkit.core.errors.UsageError, match="--resume cannot change batch_size"):
        herkit.resume(tmp_path / "api", batch_size=64)
    with pytest.raises(herkit.core.errors.UsageError, match="already holds a run"):
        herkit.train("FetchReach-v4", epochs=1, out=tmp_path / "api", **TINY)


@pytest.mark.integration
def test_a_callback_logs_every_epoch_and_stops_the_run_which_resume_continues(tmp_path):
    seen = []

    def callback(row, policy):
        seen.append((row["epoch"], policy.env_id))
        return row["epoch"] < 2  # False after epoch 2: stop there

    run = herkit.train("FetchReach-v4", epochs=4, seed=1, out=tmp_path / "run", callback=callback, **TINY)
    assert seen == [(1, "FetchReach-v4"), (2, "FetchReach-v4")] and len(run.rows) == 2
    assert len(herkit.resume(tmp_path / "run", verbose=False).rows) == 4  # to the run's own 4 epochs
    reference = herkit.train("FetchReach-v4", epochs=4, seed=1, out=tmp_path / "ref", verbose=False, **TINY)
    assert rows(tmp_path / "run") == rows(reference.path)  # stopping by callback loses nothing


@pytest.mark.integration
def test_an_env_factory_nobody_registered_trains_and_its_name_resumes_in_a_new_process(tmp_path):
    run = herkit.train(make_point_goal, epochs=1, out=tmp_path / "run", verbose=False, **TINY)
    assert run.config.env.env_id == "tests.goal_envs:make_point_goal"
    assert json.loads((run.path / "config.json").read_text())["config"]["env"]["env_id"] == run.config.env.env_id
    assert run.policy.spec.horizon == 20 and run.policy.spec.action_dim == 2  # the factory's time limit and env
    resumed = run_herkit("train", "--resume", str(run.path), "--epochs", "2")  # made again from its name
    assert resumed.returncode == 0, resumed.stderr
    assert len(rows(run.path)) == 2
    with pytest.raises(herkit.core.envs.EnvError, match="a named function or class"):
        herkit.train(lambda: make_point_goal(), epochs=0, out=tmp_path / "lambda", **TINY)


def notebook_point_goal():
    """An env factory as a notebook defines it: its module is __main__, which a spawned process lacks."""
    return make_point_goal()


notebook_point_goal.__module__ = "__main__"


@pytest.mark.integration
def test_a_factory_in_main_steps_in_this_process_where_the_default_would_split_the_envs(tmp_path, monkeypatch):
    """4 workers' 8 envs on 2 cores would step in 2 processes, which cannot import a notebook's factory."""
    monkeypatch.setenv("HERKIT_CORES", "2")
    run = herkit.train(notebook_point_goal, epochs=1, workers=4, out=tmp_path / "run", verbose=False, **TINY)
    assert run.config.env.env_id == "__main__:notebook_point_goal" and len(rows(run.path)) == 1


@pytest.mark.integration
def test_ctrl_c_in_python_checkpoints_then_raises_keyboard_interrupt_and_resume_is_exact(tmp_path):
    script = textwrap.dedent(f"""
        import herkit
        try:
            herkit.train("FetchReach-v4", epochs=1000, seed=2, out={str(tmp_path / "run")!r}, **{TINY!r})
        except KeyboardInterrupt as stopped:
            print("caught", type(stopped).__name__, stopped.run_dir, flush=True)
    """)
    proc = popen([sys.executable, "-c", script], cwd=ROOT)
    wait_for_line(proc, epoch_line(1))  # of a budget it cannot reach before the signal lands
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert f"caught Interrupted {tmp_path / 'run'}" in out
    assert "checkpoint written to" in err and "herkit.resume" in err
    assert len(rows(tmp_path / "run")) < 5
    herkit.resume(tmp_path / "run", epochs=5, verbose=False)
    reference = herkit.train("FetchReach-v4", epochs=5, seed=2, out=tmp_path / "ref", verbose=False, **TINY)
    assert rows(tmp_path / "run") == rows(reference.path)


@pytest.mark.integration
def test_the_api_notebook_runs_in_a_real_kernel(tmp_path):
    import nbclient  # dev dependencies: the test runs the notebook, it never skips it
    import nbformat

    notebook = nbformat.read(ROOT / "docs" / "python-api.ipynb", as_version=4)
    notebook.cells.insert(0, nbformat.v4.new_code_cell(f"import os; os.chdir({str(tmp_path)!r}); TINY = True"))
    nbclient.NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    ).execute()
    outputs = "".join(o.get("text", "") for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "final test success" in outputs and "resumed to epoch 2" in outputs


@pytest.mark.integration
def test_processes_2_from_python_relaunches_as_ranks_and_returns_the_run_from_disk(tmp_path):
    run = herkit.train("FetchReach-v4", epochs=1, workers=2, processes=2, out=tmp_path / "run", verbose=False, **TINY)
    assert len(run.rows) == 1 and run.config.train.processes == 2 and run.policy.env_id == "FetchReach-v4"
    assert (tmp_path / "run" / "checkpoints" / "rank1" / "latest.pt").exists()  # rank 1 trained its share
    cli = run_herkit("train", *QUICK, "--epochs", "1", "--workers", "2", "--processes", "2", "--out",
                     str(tmp_path / "cli"))  # fmt: skip
    assert cli.returncode == 0, cli.stderr
    assert rows(run.path) == rows(tmp_path / "cli")


@pytest.mark.integration
def test_where_the_cpu_has_no_bf16_kernels_the_fast_preset_runs_fp32_and_a_named_bf16_warns(
    tmp_path, monkeypatch, capsys
):
    """As on an AVX2-only CPU (an AMD EPYC Zen 3 here): emulated bf16 ran 57-66x slower than fp32."""
    monkeypatch.setattr("herkit.runtime.trainer.bf16_kernels", lambda device: False)
    fast = herkit.train("FetchReach-v4", preset="fast", epochs=0, out=tmp_path / "fast", **TINY)
    assert fast.config.agent.precision == "fp32" and fast.config.agent.algo == "tqc"
    assert "fp32 (auto: no bf16 kernels on this cpu), preset fast" in capsys.readouterr().out
    saved = json.loads((tmp_path / "fast" / "config.json").read_text())["config"]["agent"]
    assert saved["precision"] == "fp32"  # what the run used, for --resume and load_policy on any machine
    with pytest.warns(UserWarning, match="precision bf16-hidden on a cpu without bf16 kernels"):
        named = herkit.train("FetchReach-v4", precision="bf16-hidden", epochs=0, out=tmp_path / "named", **TINY)
    assert named.config.agent.precision == "bf16-hidden"  # what the user named, kept
    monkeypatch.setattr("herkit.runtime.trainer.bf16_kernels", lambda device: True)
    capsys.readouterr()
    there = herkit.train("FetchReach-v4", preset="fast", epochs=0, out=tmp_path / "there", **TINY)
    assert there.config.agent.precision == "bf16-hidden"
    assert "bf16-hidden (auto), preset fast" in capsys.readouterr().out


def test_a_run_on_an_env_whose_returns_span_one_trains_with_the_lowered_action_penalty(tmp_path):
    """The Trainer resolves the defaults from the env's probe (rewards, end on success), not its horizon
    alone: PointMaze without continuing gets 0.1 (Q in [0, 1]), recorded in config.json."""
    kwargs = {"continuing_task": False}
    run = herkit.train("PointMaze_UMaze-v3", env_kwargs=kwargs, epochs=0, out=tmp_path / "run", verbose=False, **TINY)
    assert run.config.agent.action_l2 == 0.1 and run.config.agent.target_update == "actor_step"
    saved = json.loads((tmp_path / "run" / "config.json").read_text())["config"]["agent"]
    assert saved["action_l2"] == 0.1
    # and a soft learner there leaves the entropy bonus out of its target (SAC-Lite), as the probe says
    # the env ends its episodes on success; with continuing_task (no end on success) it keeps SAC's
    for continuing, bonus in ((False, False), (True, True)):
        kwargs = {"continuing_task": continuing}
        soft = herkit.train("PointMaze_UMaze-v3", env_kwargs=kwargs, algo="tqc", epochs=0,
                            out=tmp_path / f"tqc-{continuing}", verbose=False, **TINY)  # fmt: skip
        assert soft.config.agent.entropy_in_target is bonus, continuing

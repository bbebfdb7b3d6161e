"""Training over several processes (torch.distributed, gloo): collectives, the learner step, the CLI."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from herkit.agents.base import TensorBatch
from herkit.agents.normalizer import InputNormalizer
from herkit.agents.td3 import DeterministicLearner as Learner
from herkit.core.config import make_config, resolve
from herkit.core.envs import EnvSpec
from herkit.runtime import distributed
from tests.conftest import QUICK, assert_resumes_to, reference_and_interrupted, rows, run_herkit, tensor_batch

SPEC = EnvSpec("Toy-v0", obs_dim=5, goal_dim=3, action_dim=2, max_action=1.0, horizon=10)


def test_world_from_torchrun_environment():
    assert distributed.from_env({}) == distributed.SINGLE
    assert distributed.from_env({"WORLD_SIZE": "1", "RANK": "0"}).main
    w = distributed.from_env({"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2"})
    assert (w.rank, w.size, w.local_rank, w.local_size, w.main) == (3, 4, 1, 2, False)


def test_single_process_collectives_are_identities():
    x = np.array([1.0, 2.5])
    assert np.array_equal(distributed.all_sum(x), x) and np.array_equal(distributed.all_max(x), x)
    assert distributed.broadcast_object("run") == "run" and distributed.gather_objects(3) == [3]
    p = torch.nn.Parameter(torch.ones(3))
    p.grad = torch.full((3,), 2.0)
    distributed.average_gradients([p])
    assert torch.equal(p.grad, torch.full((3,), 2.0))


def full_batch(n=64, demo=False):
    """With ``demo``, the last 8 rows of each half are demo rows (as each rank's sampler puts them)."""
    b = tensor_batch(n, seed=5, in_dim=8)
    if not demo:
        return b
    is_demo = torch.zeros(n, dtype=torch.bool)
    is_demo[n // 2 - 8 : n // 2] = is_demo[n - 8 :] = True
    return TensorBatch(b.inputs, b.next_inputs, b.action, b.reward, is_demo)


def halves(batch, rank):
    n = batch.inputs.shape[0] // 2
    rows_ = slice(rank * n, (rank + 1) * n)
    is_demo = batch.is_demo[rows_] if batch.is_demo is not None else None
    return TensorBatch(batch.inputs[rows_], batch.next_inputs[rows_], batch.action[rows_], batch.reward[rows_], is_demo)


def learner(grad_hook=None, demo=False, workers=1):
    """DDPG; with ``demo``, BC with the Q-filter at the paper's weights, 8 demo rows per worker."""
    settings = {"algo": "ddpg", "hidden_size": 16, **({"dataset": "x", "demo_batch": 8} if demo else {})}
    cfg = resolve(make_config(settings), SPEC.horizon)
    demos = cfg.demos if demo else None
    return Learner(SPEC, cfg.agent, torch.device("cpu"), seed=0, grad_hook=grad_hook, demos=demos, workers=workers)


def _rank_main(rank, init_file, out_dir):
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=2)
    try:
        x = np.array([rank + 1.0, 10.0 * rank])
        sums, maxes = distributed.all_sum(x), distributed.all_max(x)
        gathered = distributed.gather_objects(("rank", rank))
        named = distributed.broadcast_object(f"from {rank}")
        # each rank normalises its own data; the statistics must be those of both ranks' data
        data = np.random.default_rng(rank).normal(size=(7 + rank, 8)).astype(np.float32)
        norm = InputNormalizer(5, 3, 200.0, 0.01, 5.0)
        norm.update(data[:, :5], data[:, 5:], distributed.all_sum)
        # one learner step on half the batch each, gradients averaged
        ln = learner(distributed.average_gradients)
        for _ in range(3):
            ln.update(halves(full_batch(), rank))
        # the same with demo rows: --workers 2 --processes 2, one worker per rank
        demo_ln = learner(distributed.average_gradients, demo=True, workers=1)
        for _ in range(3):
            demo_ln.update(halves(full_batch(demo=True), rank))
        torch.save(
            {
                "sums": sums,
                "maxes": maxes,
                "gathered": gathered,
                "named": named,
                "norm": norm.state_dict(),
                "actor": ln.actor.state_dict(),
                "critic": ln.critic.state_dict(),
                "demo_actor": demo_ln.actor.state_dict(),
            },
            os.path.join(out_dir, f"rank{rank}.pt"),
        )
    finally:
        dist.destroy_process_group()


def _threads() -> list[str]:
    names = []
    for task in os.listdir("/proc/self/task"):
        try:
            names.append(open(f"/proc/self/task/{task}/comm").read().strip())
        except OSError:  # a thread that ended meanwhile
            pass
    return names


def _leaving_rank(rank, port, out_dir):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2")
    world = distributed.from_env()
    distributed.init(world, "cpu")
    ln = learner(distributed.average_gradients)  # builds the optimisers, which import torch._dynamo
    ln.update(halves(full_batch(), rank))
    up = _threads()
    distributed.shutdown()
    torch.save({"up": up, "left": _threads()}, os.path.join(out_dir, f"threads{rank}.pt"))


@pytest.mark.integration
@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="reads thread names from /proc")
def test_leaving_the_process_group_stops_its_threads(tmp_path):
    # gloo threads left running into the interpreter's exit can abort a rank that finished its
    # run (status 134): what a process group still referenced after destroy_process_group does
    mp.spawn(_leaving_rank, args=(distributed._free_port(), str(tmp_path)), nprocs=2, join=True)
    for rank in (0, 1):
        seen = torch.load(tmp_path / f"threads{rank}.pt")
        assert any("gloo" in name for name in seen["up"])  # the probe sees them while the group is up
        assert not [name for name in seen["left"] if "gloo" in name or "tcpstore" in name], seen["left"]


@pytest.mark.integration
def test_two_ranks_sum_stats_and_take_the_full_batch_step(tmp_path):
    mp.spawn(_rank_main, args=(str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in (0, 1))
    assert np.array_equal(r0["sums"], [3.0, 10.0]) and np.array_equal(r1["maxes"], [2.0, 10.0])
    assert r0["gathered"] == r1["gathered"] == [("rank", 0), ("rank", 1)]
    assert r0["named"] == r1["named"] == "from 0"
    # the normaliser saw both ranks' rows, 7 + 8
    both = np.concatenate([np.random.default_rng(r).normal(size=(7 + r, 8)).astype(np.float32) for r in (0, 1)])
    ref = InputNormalizer(5, 3, 200.0, 0.01, 5.0)
    ref.update(both[:, :5], both[:, 5:])
    for part in ("obs", "goal"):
        assert r0["norm"][part]["count"] == r1["norm"][part]["count"] == 15
        torch.testing.assert_close(r0["norm"][part]["sum"], ref.state_dict()[part]["sum"])
        torch.testing.assert_close(r1["norm"][part]["sumsq"], ref.state_dict()[part]["sumsq"])
    # both ranks hold the same networks, and they are those of one learner stepping on the whole batch
    single = learner()
    for _ in range(3):
        single.update(full_batch())
    for key, value in single.critic.state_dict().items():
        assert torch.equal(r0["critic"][key], r1["critic"][key])
        torch.testing.assert_close(r0["critic"][key], value, rtol=1e-4, atol=1e-5)
    for key, value in single.actor.state_dict().items():
        assert torch.equal(r0["actor"][key], r1["actor"][key])
        torch.testing.assert_close(r0["actor"][key], value, rtol=1e-4, atol=1e-5)
    assert not torch.equal(learner().actor.net[0].weight, single.actor.net[0].weight)  # it did move
    # with demos: the step of one learner for both workers on the whole batch (BC summed per worker)
    single_demo = learner(demo=True, workers=2)
    for _ in range(3):
        single_demo.update(full_batch(demo=True))
    for key, value in single_demo.actor.state_dict().items():
        assert torch.equal(r0["demo_actor"][key], r1["demo_actor"][key])
        torch.testing.assert_close(r0["demo_actor"][key], value, rtol=1e-4, atol=1e-5)
    assert not torch.equal(single_demo.actor.net[0].weight, single.actor.net[0].weight)  # BC changed the step


def ckpt(run, rank):
    sub = "" if rank == 0 else f"rank{rank}/"
    return torch.load(run / "checkpoints" / f"{sub}latest.pt", weights_only=True)


TWO = ("--workers", "2", "--processes", "2")


@pytest.mark.integration
def test_processes_run_keeps_ranks_identical_and_counts_everything(tmp_path):
    run = tmp_path / "run"
    r = run_herkit("train", *QUICK, *TWO, "--epochs", "2", "--out", str(run))
    assert r.returncode == 0, r.stderr
    assert "(batch 512, 2 processes)" in r.stdout and r.stdout.count("epoch 2/2") == 1  # rank 0 talks
    a, b = ckpt(run, 0), ckpt(run, 1)
    assert a["world"] == {"rank": 0, "size": 2} and b["world"] == {"rank": 1, "size": 2}
    for part in ("actor", "critic", "actor_target", "critic_target"):
        for key, value in a["learner"][part].items():
            assert torch.equal(value, b["learner"][part][key]), (part, key)
    assert a["learner"]["updates"] == b["learner"]["updates"] == 2 * 2 * 5
    assert not torch.equal(a["learner"]["generator"], b["learner"]["generator"])  # own smoothing noise
    assert a["rngs"]["env"] != b["rngs"]["env"]  # own episodes
    norm_a, norm_b = a["policy"]["normalizer"]["obs"], b["policy"]["normalizer"]["obs"]
    assert torch.equal(norm_a["sum"], norm_b["sum"])
    # 2 epochs x 2 cycles x 2 ranks x 2 episodes x 50 steps: the normaliser counts both ranks' transitions
    assert norm_a["count"] == 2 * 2 * 2 * 2 * 50
    progress = rows(run)
    assert [int(p["env_steps"]) for p in progress] == [400, 800]
    assert [int(p["buffer/episodes"]) for p in progress] == [8, 16]
    assert not (run / "checkpoints" / "rank1" / "best.pt").exists()
    again = tmp_path / "again"
    assert run_herkit("train", *QUICK, *TWO, "--epochs", "2", "--out", str(again)).returncode == 0
    assert rows(again) == progress  # deterministic


@pytest.mark.integration
def test_ctrl_c_stops_every_rank_at_one_boundary_and_resumes_exactly(tmp_path):
    reference, run, proc = reference_and_interrupted(tmp_path, (*QUICK, *TWO), epochs=5, interrupted_epochs=1000)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)  # what a terminal's Ctrl-C delivers: to the launcher only
    assert proc.wait(timeout=60) == 130
    assert "checkpoint written" in proc.stderr.read()
    positions = [(ckpt(run, r)["progress"]["epoch"], ckpt(run, r)["progress"]["cycle"]) for r in (0, 1)]
    assert positions[0] == positions[1] and (1, 0) <= positions[0] < (5, 0)
    assert_resumes_to(run, reference, "--epochs", "5")  # --resume relaunches the two ranks by itself


@pytest.mark.integration
def test_a_rank_one_checkpoint_behind_resumes_both_from_the_common_point(tmp_path):
    reference = tmp_path / "ref"
    assert run_herkit("train", *QUICK, *TWO, "--epochs", "3", "--out", str(reference)).returncode == 0
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, *TWO, "--epochs", "2", "--out", str(run)).returncode == 0
    # as if rank 1 was killed while writing its epoch-2 checkpoint, between moving the old one to
    # latest.prev.pt and putting the new one in place
    (run / "checkpoints" / "rank1" / "latest.pt").unlink()
    r = run_herkit("train", "--resume", str(run), "--epochs", "3")
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stdout and "after epoch 1" in r.stdout
    assert rows(run) == rows(reference)


@pytest.mark.integration
def test_resume_with_another_process_count_says_how(tmp_path):
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--workers", "2", "--epochs", "1", "--out", str(run)).returncode == 0
    code = "import sys; from herkit.runtime.distributed import launch; sys.exit(launch(2, sys.argv[1:]))"
    r = subprocess.run(
        [sys.executable, "-c", code, "train", "--resume", str(run)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 2
    assert "trained by 1 process(es); resume it with as many" in r.stderr


@pytest.mark.integration
def test_under_torchrun_an_env_beyond_fetch_gets_a_worker_per_process(tmp_path):
    """Launched as torchrun launches (no --processes): the default of one worker per process counts
    torchrun's processes, not --processes' 1 (which made 1 worker that could not split over 2)."""
    run = tmp_path / "run"
    argv = ["train", "--env", "tests.goal_envs:PointMass-v0", "--epochs", "1", "--cycles", "2", "--threads", "1",
            "--batches-per-cycle", "2", "--test-rollouts", "1", "--out", str(run)]  # fmt: skip
    code = "import sys; from herkit.runtime.distributed import launch; sys.exit(launch(2, sys.argv[1:]))"
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    train = json.loads((run / "config.json").read_text())["config"]["train"]
    assert train["workers"] == 2 and train["processes"] == 2


def test_workers_must_split_over_processes(capsys):
    from herkit.cli import main

    assert main(["train", *QUICK, "--workers", "3", "--processes", "2"]) == 2
    assert "workers (3) must split evenly over processes (2)" in capsys.readouterr().err


@pytest.mark.integration
def test_a_dead_rank_ends_the_run_and_the_last_checkpoint_resumes_exactly(tmp_path):
    reference, run, proc = reference_and_interrupted(tmp_path, (*QUICK, *TWO), epochs=3)
    ranks = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert len(ranks) == 2
    os.kill(int(ranks[1]), signal.SIGKILL)
    killed = time.monotonic()
    assert proc.wait(timeout=120) != 0
    assert time.monotonic() - killed < 60  # the other rank did not hang in a collective
    assert subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True).returncode == 1  # none left
    assert_resumes_to(run, reference)

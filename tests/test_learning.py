"""Learning tier: real FetchReach-v4 training through the CLI (the paper's recipe, 1 worker)."""

import csv
import json

import pytest

from tests.conftest import run_herkit

pytestmark = pytest.mark.learning


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_fetch_reach_learns_within_5_epochs(tmp_path, algo):
    run = tmp_path / algo
    r = run_herkit(
        "train",
        "--env",
        "FetchReach-v4",
        "--algo",
        algo,
        "--epochs",
        "5",
        "--seed",
        "0",
        "--device",
        "cpu",
        "--out",
        str(run),
    )
    assert r.returncode == 0, r.stderr
    with open(run / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    success = [float(row["test/success_rate"]) for row in rows]
    assert len(success) == 5
    assert max(success) >= 0.9, f"{algo} test success per epoch: {success}"
    # The trained result: the final policy (best.pt is chosen on only 10 test episodes per epoch).
    ev = run_herkit("eval", str(run), "--checkpoint", "latest", "--episodes", "50", "--seed", "123", "--json")
    assert ev.returncode == 0, ev.stderr
    result = json.loads(ev.stdout)
    assert result["episodes"] == 50 and result["success_rate"] >= 0.9, result

"""scripts/evaluate_results.py --merge: one new run's evaluation added to a results tree's
evaluation.json without replaying every other policy, and refused where the two would not compare."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from herkit.lab import reevaluate as ev

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "evaluate_results.py"


def entry(run: str, rate: float) -> dict:
    return {"run": run, "success_rate": rate}


def test_merge_replaces_the_new_runs_keeps_the_others_and_sorts_part_by_part():
    saved = {
        "episodes": 100,
        "seed": 7,
        "runs": [entry("FetchSlide-v4/TD3-HER/s1", 0.5), entry("FetchPickAndPlace-v4/DDPG-HER/s1", 0.9)],
    }
    new = {
        "episodes": 100,
        "seed": 7,
        "runs": [entry("FetchSlide-v4/TD3-HER/s1", 0.7), entry("FetchSlide-v4/DDPG-HER/s2", 0.4)],
    }
    merged = ev.merge_runs(saved, new)
    assert [(r["run"], r["success_rate"]) for r in merged["runs"]] == [
        ("FetchPickAndPlace-v4/DDPG-HER/s1", 0.9),
        ("FetchSlide-v4/DDPG-HER/s2", 0.4),
        ("FetchSlide-v4/TD3-HER/s1", 0.7),  # the new evaluation, not the saved one
    ]
    assert (merged["episodes"], merged["seed"]) == (100, 7)
    # part by part "TD3-HER" comes before "TD3-HER-demos"; as whole strings "-" < "/" would not
    runs = [entry("a/TD3-HER-demos/s1", 0), entry("a/TD3-HER/s1", 0)]
    parts = ev.merge_runs({**saved, "runs": []}, {**new, "runs": runs})
    assert [r["run"] for r in parts["runs"]] == ["a/TD3-HER/s1", "a/TD3-HER-demos/s1"]


@pytest.mark.parametrize("changed", [{"seed": 8}, {"episodes": 40}])
def test_merge_refuses_evaluations_from_another_seed_or_episode_count(changed):
    saved = {"episodes": 100, "seed": 7, "runs": [entry("x/s1", 0.5)]}
    with pytest.raises(ValueError, match="without --merge"):
        ev.merge_runs(saved, {"episodes": 100, "seed": 7, "runs": [], **changed})


def test_runs_are_named_from_the_json_files_directory_when_merging(tmp_path):
    run = tmp_path / "paper" / "FetchSlide-v4" / "TD3-HER" / "s2"
    run.mkdir(parents=True)
    out = tmp_path / "paper" / "evaluation.json"
    assert ev.run_name(run, run, out, merge=True) == "FetchSlide-v4/TD3-HER/s2"
    assert ev.run_name(run, tmp_path / "paper" / "FetchSlide-v4", out, merge=False) == "TD3-HER/s2"
    with pytest.raises(ValueError, match="is not under"):
        ev.run_name(run, run, tmp_path / "elsewhere" / "evaluation.json", merge=True)


def script(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


def test_the_cli_refuses_a_mismatched_file_before_evaluating_and_leaves_it_as_it_was(tmp_path):
    out = tmp_path / "evaluation.json"
    text = json.dumps({"episodes": 100, "seed": 7, "runs": [entry("x/s1", 0.5)]})
    out.write_text(text)
    r = script(str(tmp_path), "--episodes", "40", "--seed", "7", "--json", str(out), "--merge")
    assert r.returncode == 2
    assert "episodes 100 and seed 7 in the file, episodes 40 and seed 7 now" in r.stderr
    assert out.read_text() == text
    r = script(str(tmp_path), "--merge")
    assert r.returncode == 2 and "--merge needs --json" in r.stderr

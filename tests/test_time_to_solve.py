"""The time-to-solve protocol's verdict (herkit.lab.solve's ``analyse``, which benchmarks/time_to_solve.py
runs) on made-up curves."""

from __future__ import annotations

import json

import pytest

from herkit.lab import solve as time_to_solve


def rows(curve, epoch_s=10.0):
    return [{"epoch": i + 1, "wall_s": (i + 1) * epoch_s, "test/success_rate": s} for i, s in enumerate(curve)]


def solved_at(epoch, budget=10):
    """A curve at 0.2 until ``epoch``, where it reaches 0.95 and stops (runs stop at 0.9)."""
    return [0.2] * (epoch - 1) + [0.95] if epoch <= budget else [0.2] * budget


def analyse(base_epochs, variant_epochs, budget=10, clocks=None):
    runs = {
        "base": {seed: rows(solved_at(e, budget)) for seed, e in enumerate(base_epochs, 1)},
        "fast": {seed: rows(solved_at(e, budget), epoch_s=5.0) for seed, e in enumerate(variant_epochs, 1)},
    }
    return time_to_solve.analyse(runs, clocks or {}, "base", budget)


def test_first_reaching_gives_the_epoch_and_wall_of_the_first_hit():
    hit = time_to_solve.first_row_reaching(rows([0.1, 0.5, 0.9, 0.95]), 0.9)
    assert hit is not None and (hit["epoch"], hit["wall_s"]) == (3, 30.0)
    assert time_to_solve.first_row_reaching(rows([0.1, 0.4]), 0.5) is None


def test_a_variant_as_early_on_five_seeds_may_become_the_default():
    out = analyse([6, 7, 8, 9, 10], [7, 7, 8, 8, 9])
    fast = out["variants"]["fast"]
    assert fast["median_epoch_0.9"] == 8 and out["variants"]["base"]["median_epoch_0.9"] == 8
    assert fast["median_wall_0.9_s"] == 40.0  # 8 epochs x 5 s
    assert fast["paired"]["differences"][1]["epoch_0.9"] == 1  # seed 1: 7 against 6
    assert fast["protocol"]["may_become_default"]


@pytest.mark.parametrize(
    "variant, failed_check",
    [
        ([8, 9, 10, 10, 10], "median epoch to 0.9 at most 1 later"),  # median 10 against 8
        ([6, 7, 8, 9, 11], "no more seeds failing 0.9"),  # seed 5 never gets there (budget 10)
    ],
)
def test_later_or_failing_variants_may_not(variant, failed_check):
    protocol = analyse([6, 7, 8, 9, 10], variant)["variants"]["fast"]["protocol"]
    assert not protocol["checks"][failed_check] and not protocol["may_become_default"]
    assert protocol["checks"]["5 paired seeds"]


def test_failures_count_as_later_than_the_budget_and_four_pairs_are_not_enough():
    out = analyse([6, 7, 8, 11], [6, 7, 8, 11])  # a baseline seed that fails too: still no more failures
    fast = out["variants"]["fast"]
    assert fast["failed_0.9"] == 1 and fast["median_epoch_0.9_with_failures"] == 7.5  # (7 + 8) / 2
    assert fast["median_epoch_0.9"] == 7  # of the seeds that got there
    checks = fast["protocol"]["checks"]
    assert checks["no more seeds failing 0.9"] and checks["median epoch to 0.9 at most 1 later"]
    assert not checks["5 paired seeds"] and not fast["protocol"]["may_become_default"]


def test_mean_success_is_compared_over_the_epochs_both_runs_of_a_pair_have():
    runs = {
        "base": {s: rows([0.0, 0.5, 0.95]) for s in range(1, 6)},
        # lower in 4 of 5 pairs over their common 3 epochs, though its later epochs are all high
        "fast": {s: rows([0.0, 0.4 if s < 5 else 0.6, 0.95, 0.99]) for s in range(1, 6)},
    }
    out = time_to_solve.analyse(runs, {"fast": {1: 20.0}}, "base", 30)
    fast = out["variants"]["fast"]
    assert fast["paired"]["pairs_with_lower_mean"] == 4
    assert not fast["protocol"]["checks"]["mean success lower in at most 3 pairs"]
    assert fast["seeds"][1]["sb3_epochs_0.9"] == pytest.approx(30.0 / 20.0)  # wall at epoch 3 over the clock


def paired(base_curves, variant_curves, budget=10, unfinished=frozenset()):
    runs = {
        "base": {seed: rows(c) for seed, c in base_curves.items()},
        "fast": {seed: rows(c) for seed, c in variant_curves.items()},
    }
    return time_to_solve.analyse(runs, {}, "base", budget, unfinished)["variants"]["fast"]


@pytest.mark.parametrize(
    "variant, passes, verdict",
    [
        ([7, 8, 9, 10, 10], True, False),  # median 9 against 8: exactly 1 later (but lower in all 5 pairs)
        ([8, 9, 10, 10, 10], False, False),  # 2 later
        ([2, 2, 3, 3, 3], True, True),  # much sooner
        ([6, 7, 8, 9, 10], True, True),  # the same curves: no pair is lower
    ],
)
def test_the_median_allows_one_epoch_later_and_any_sooner(variant, passes, verdict):
    protocol = analyse([6, 7, 8, 9, 10], variant)["variants"]["fast"]["protocol"]
    assert protocol["checks"]["median epoch to 0.9 at most 1 later"] is passes
    assert protocol["may_become_default"] is verdict


def test_a_seed_that_never_solves_ranks_after_the_budget_and_the_latest_solve():
    # Budget 10, but a run made elsewhere solved at 14: a failure ranks at 15, after it.
    fast = paired(
        {1: solved_at(4), 2: solved_at(4), 3: solved_at(14, 14)},
        {1: solved_at(4), 2: solved_at(99), 3: solved_at(99)},
    )
    assert fast["paired"]["median_epoch_0.9"] == [15, 4] and fast["paired"]["never_ranked_as"] == 15
    assert fast["median_epoch_0.9_with_failures"] == 11  # its own seeds alone: none later than the budget
    odd = paired({s: solved_at(3) for s in (1, 2, 3)}, {1: solved_at(3), 2: solved_at(99), 3: solved_at(99)})
    assert odd["median_epoch_0.9_with_failures"] == 11  # budget + 1, as no solve came later
    assert odd["seeds"][2]["epoch_0.9"] is None and odd["failed_0.9"] == 2


def test_the_verdict_compares_medians_that_count_the_failures():
    # Two seeds each never solve; of the solved ones the variant's median (1) is sooner, but with the
    # failures ranked it is 9 against 4.
    fast = paired(
        {1: solved_at(4), 2: solved_at(4), 3: solved_at(4), 4: solved_at(99), 5: solved_at(99)},
        {1: solved_at(1), 2: solved_at(1), 3: solved_at(9), 4: solved_at(99), 5: solved_at(99)},
    )
    assert fast["median_epoch_0.9"] == 1 and fast["paired"]["median_epoch_0.9"] == [9, 4]
    checks = fast["protocol"]["checks"]
    assert not checks["median epoch to 0.9 at most 1 later"]
    assert checks["no more seeds failing 0.9"] and checks["mean success lower in at most 3 pairs"]


@pytest.mark.parametrize("lower, passes", [(3, True), (4, False)])
def test_mean_success_may_be_lower_in_three_pairs_not_four(lower, passes):
    base = {s: [0.5, 0.95] for s in range(1, 6)}
    fast = paired(base, {s: [0.4 if s <= lower else 0.5, 0.95] for s in range(1, 6)})
    assert fast["paired"]["pairs_with_lower_mean"] == lower
    assert fast["protocol"]["checks"]["mean success lower in at most 3 pairs"] is passes


def test_a_baseline_that_went_on_past_0_9_is_compared_up_to_its_solve():
    """A run made elsewhere (fp32 seed 1's) did not stop at 0.9: its epochs after it are not counted."""
    base = {s: [0.2, 0.2, 0.95, 1.0, 1.0, 1.0] for s in range(1, 6)}
    fast = paired(base, {s: [0.6, 0.6, 0.6, 0.6, 0.6, 0.95] for s in range(1, 6)})
    assert fast["paired"]["pairs_with_lower_mean"] == 0  # 0.6 against 0.45 over epochs 1-3
    assert fast["protocol"]["checks"]["mean success lower in at most 3 pairs"]
    assert paired(base, base)["seeds"][1]["mean_success"] == pytest.approx(0.45)


def test_a_third_variant_does_not_change_how_a_pairs_failures_rank():
    """Six pairs: the variant at 9 on five seeds and failing one, the baseline at 2, 2, 2 and failing 3
    (budget 10, a failure ranks 11: medians 9 against 6.5). Another variant's run solved at epoch 20
    must not move this pair's failures to 21 (which would give 9 against 11.5)."""
    base = {s: solved_at(2) for s in (1, 2, 3)} | {s: solved_at(99) for s in (4, 5, 6)}
    fast = {s: solved_at(9) for s in range(1, 6)} | {6: solved_at(99)}
    runs = {"base": {s: rows(c) for s, c in base.items()}, "fast": {s: rows(c) for s, c in fast.items()}}
    alone = time_to_solve.analyse(runs, {}, "base", 10)["variants"]["fast"]
    assert alone["paired"]["median_epoch_0.9"] == [9, 6.5] and alone["paired"]["never_ranked_as"] == 11
    runs["long"] = {1: rows(solved_at(20, 20))}
    beside = time_to_solve.analyse(runs, {}, "base", 10)["variants"]["fast"]
    assert beside["paired"] == alone["paired"] and not beside["protocol"]["may_become_default"]


def test_failures_and_medians_are_counted_over_the_paired_seeds_only():
    six = {s: solved_at(5) for s in range(1, 6)} | {6: solved_at(99)}  # the baseline's seed 6 has no pair
    fast = paired(six, {**{s: solved_at(5) for s in range(1, 5)}, 5: solved_at(99)})
    assert fast["paired"]["failed_0.9"] == [1, 0]  # seed 5 failed, which the baseline solved
    assert not fast["protocol"]["checks"]["no more seeds failing 0.9"]
    # The variant's seed 6 failed; the baseline's seed 5 is still running: that pair does not count yet.
    base = {**{s: solved_at(5) for s in (1, 2, 3, 4, 6)}, 5: [0.1, 0.2]}
    fast = paired(base, six, unfinished=frozenset({("base", 5)}))
    assert fast["paired"]["seeds"] == [1, 2, 3, 4, 6] and fast["paired"]["failed_0.9"] == [1, 0]
    fast = paired(base, {s: solved_at(5) for s in range(1, 6)} | {6: solved_at(5)}, unfinished=frozenset({("base", 5)}))
    assert fast["paired"]["seeds"] == [1, 2, 3, 4, 6] and fast["protocol"]["may_become_default"]


def test_main_keeps_a_finished_extra_run_while_the_sweeps_own_run_of_it_is_unfinished(monkeypatch, tmp_path, capsys):
    from herkit.runtime.logger import write_progress

    def write(path, curve):
        path.mkdir(parents=True, exist_ok=True)
        write_progress(path / "progress.csv", rows(curve))

    class Run:
        def __init__(self, variant, seed, done):
            self.variant, self.seed, self.name, self.done = variant, seed, f"E/{variant}/s{seed}", done
            self.out, self.target, self.env_id = tmp_path / "runs" / variant / f"s{seed}", 10, "PointMass-v0"

        def finished(self):
            return self.done

    spec_runs = [Run("base", 1, False), Run("fast", 1, True)]
    write(spec_runs[0].out, [0.1])  # the sweep's own run of base seed 1 started, then stopped
    write(spec_runs[1].out, solved_at(4))
    write(tmp_path / "extra", solved_at(3))
    spec = type("Spec", (), {"runs": spec_runs, "in_sb3_epochs": frozenset()})
    monkeypatch.setattr(time_to_solve.sweep, "load", lambda path, log: spec)
    argv = ["tts", "s.toml", "--baseline", "base", "--no-train", "--extra", f"base/s1={tmp_path / 'extra'}"]
    monkeypatch.setattr("sys.argv", [*argv, "-o", str(tmp_path / "out")])
    assert time_to_solve.main() == 0
    result = json.loads((tmp_path / "out.json").read_text())
    base = result["variants"]["base"]
    assert base["seeds"]["1"]["epoch_0.9"] == 3 and base["unfinished"] == []
    assert result["variants"]["fast"]["paired"]["seeds"] == [1]
    spec_runs[0].done = True  # once it has finished, the sweep's own run counts
    write(spec_runs[0].out, solved_at(6))
    assert time_to_solve.main() == 0
    assert json.loads((tmp_path / "out.json").read_text())["variants"]["base"]["seeds"]["1"]["epoch_0.9"] == 6
    spec.in_sb3_epochs = frozenset({"fast"})  # the spec's [protocol] reaches the verdict
    assert time_to_solve.main() == 0
    assert json.loads((tmp_path / "out.json").read_text())["variants"]["fast"]["protocol"]["unit"] == "sb3_epochs"


def test_env_steps_to_solve_and_a_note_where_epochs_differ_in_size():
    def with_steps(curve, per_epoch):
        return [{**r, "env_steps": r["epoch"] * per_epoch} for r in rows(curve)]

    runs = {
        "base": {s: with_steps(solved_at(8, 30), 20_000) for s in range(1, 6)},  # 4 workers: 20k steps an epoch
        "w1": {s: with_steps(solved_at(12, 30), 5_000) for s in range(1, 6)},  # 1 worker: 5k
        "same": {s: with_steps(solved_at(8, 30), 20_000) for s in range(1, 6)},
    }
    out = time_to_solve.analyse(runs, {}, "base", 30)
    w1, base = out["variants"]["w1"], out["variants"]["base"]
    assert w1["seeds"][1]["env_steps_0.9"] == 60_000 and base["seeds"][1]["env_steps_0.9"] == 160_000
    assert w1["median_env_steps_0.9"] == 60_000
    assert not w1["protocol"]["checks"]["median epoch to 0.9 at most 1 later"]  # the protocol as written
    assert "5,000, 20,000" in w1["protocol"]["note"] and "note" not in out["variants"]["same"]["protocol"]
    text = time_to_solve.table(out)
    assert "| w1 | 1 | 12 | 12 | 60k |" in text and "compare env steps" in text


def test_the_figure_puts_runs_of_unlike_epochs_on_one_env_step_axis_beside_the_published_point(tmp_path):
    uneven = [5_000, 9_000, 15_000, 18_000]  # an env that ends episodes early: epochs of unequal size
    runs = {
        "base": {1: [{**r, "env_steps": r["epoch"] * 20_000} for r in rows(solved_at(3, 30))]},
        "w1": {1: [{**r, "env_steps": steps} for r, steps in zip(rows(solved_at(4, 30), 30.0), uneven)]},
    }
    fig = time_to_solve.plot(time_to_solve.analyse(runs, {}, "base", 30), tmp_path / "f.png", "FetchPush-v4")
    by_steps = {line.get_label(): line for line in fig.axes[1].get_lines()}
    assert list(by_steps["base"].get_xdata()) == pytest.approx([0.02, 0.04, 0.06])  # millions of env steps
    assert list(by_steps["w1"].get_xdata()) == pytest.approx([0.005, 0.009, 0.015, 0.018])
    by_wall = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert list(by_wall["w1"].get_xdata()) == pytest.approx([0.5, 1.0, 1.5, 2.0])  # minutes
    assert list(by_wall["w1"].get_ydata()) == [0.2, 0.2, 0.2, 0.95]
    star = by_steps["spitis/mrl: 0.9 at ~0.27M"]
    assert list(star.get_xdata()) == [0.27] and list(star.get_ydata()) == [0.9]
    assert (tmp_path / "f.png").stat().st_size > 0
    fig = time_to_solve.plot(time_to_solve.analyse(runs, {}, "base", 30), tmp_path / "g.png", "PointMass-v0")
    assert not any("mrl" in str(line.get_label()) for line in fig.axes[1].get_lines())  # nothing published


def test_an_unfinished_run_is_shown_but_neither_fails_nor_pairs():
    runs = {
        "base": {s: rows(solved_at(8, 30)) for s in range(1, 6)},
        "fast": {**{s: rows(solved_at(8, 30)) for s in range(1, 5)}, 5: rows([0.1, 0.2])},  # seed 5 still running
    }
    out = time_to_solve.analyse(runs, {}, "base", 30, unfinished=frozenset({("fast", 5)}))
    fast = out["variants"]["fast"]
    assert fast["failed_0.9"] == 0 and fast["unfinished"] == [5]
    assert fast["paired"]["seeds"] == [1, 2, 3, 4] and not fast["protocol"]["checks"]["5 paired seeds"]
    assert fast["median_epoch_0.9_with_failures"] == 8  # seed 5 is not counted as a failure (budget + 1)
    assert "| fast | 5 (unfinished, 2 epochs) |" in time_to_solve.table(out)
    only_running = time_to_solve.analyse({**runs, "new": {1: rows([0.1])}}, {}, "base", 30, frozenset({("new", 1)}))
    assert only_running["variants"]["new"]["median_epoch_0.9_with_failures"] is None
    assert not only_running["variants"]["new"]["protocol"]["may_become_default"]
    counted = time_to_solve.analyse(runs, {}, "base", 30)["variants"]["fast"]  # as a finished run: it failed
    assert counted["failed_0.9"] == 1 and counted["paired"]["seeds"] == [1, 2, 3, 4, 5]
    empty = time_to_solve.analyse({**runs, "fast": {**runs["fast"], 5: []}}, {}, "base", 30)["variants"]["fast"]
    assert empty["unfinished"] == [5] and empty["paired"]["seeds"] == [1, 2, 3, 4]  # no epoch: not a pair (was a crash)


def test_the_clock_is_the_mean_of_the_timings_before_and_after_a_run_where_both_exist():
    assert time_to_solve.clock_seconds(40.0) == 40.0 and time_to_solve.clock_seconds(None) is None
    assert time_to_solve.clock_seconds({"before": 30.0, "after": 50.0}) == 40.0
    assert time_to_solve.clock_seconds({"before": 30.0}) == 30.0  # a run cut short: no timing after it
    assert time_to_solve.clock_seconds({}) is None
    runs = {"base": {1: rows(solved_at(3, 30))}, "fast": {1: rows(solved_at(3, 30)), 2: rows(solved_at(3, 30))}}
    clocks = {"base": {1: 20.0}, "fast": {1: {"before": 10.0, "after": 30.0}, 2: {"before": 15.0}}}
    out = time_to_solve.analyse(runs, clocks, "base", 30)
    fast, base = out["variants"]["fast"]["seeds"], out["variants"]["base"]["seeds"]
    assert fast[1]["sb3_epochs_0.9"] == pytest.approx(30.0 / 20.0) and fast[1]["sb3_epoch_s"] == 20.0
    assert fast[2]["sb3_epochs_0.9"] == pytest.approx(30.0 / 15.0) and base[1]["sb3_epochs_0.9"] == 1.5
    assert "| fast | 1 | 3 | 3 | - | 0.5 | 1.5 | 20.0 (10.0 / 30.0) |" in time_to_solve.table(out)


def test_run_sweep_times_the_machine_before_every_run_and_after_the_ones_that_finished(monkeypatch, tmp_path):
    class Run:
        def __init__(self, seed, finishes):
            self.variant, self.seed, self.name, self.finishes, self.done = "v", seed, f"E/v/s{seed}", finishes, False
            self.state, self.message, self.out = "", "", tmp_path / f"s{seed}"

        def finished(self):
            return self.done

    runs = [Run(3, True), Run(1, True), Run(2, False), Run(4, True)]
    runs[3].done = True  # finished before: neither run nor timed
    spec = type("Spec", (), {"runs": runs, "out": tmp_path, "spec_path": tmp_path / "s.toml", "log": print})
    timings = iter([31.0, 49.0, 33.0, 99.0])
    ran = []

    def run_one(single):
        (run,) = single.runs
        ran.append(run.name)
        run.done = run.finishes
        return not run.finishes

    monkeypatch.setattr(time_to_solve.sweep, "load", lambda path, log: spec)
    monkeypatch.setattr(time_to_solve.sweep, "Sweep", lambda runs, *a: type("S", (), {"runs": runs})())
    monkeypatch.setattr(time_to_solve.sweep, "run", run_one)
    clocks, saves = {}, []
    time_to_solve.run_sweep(
        tmp_path / "s.toml", clocks, "FetchPush-v4", lambda: saves.append(json.dumps(clocks)), {("v", 3)},
        clock=lambda env, seed: next(timings), seeds={1, 2, 4},
    )  # fmt: skip
    assert ran == ["E/v/s1", "E/v/s2"]  # s3 left out by --seeds (it would go last: --extra has it), s4 done
    time_to_solve.run_sweep(
        tmp_path / "s.toml", {}, "FetchPush-v4", lambda: None, {("v", 3)}, clock=lambda env, seed: 1.0
    )  # fmt: skip
    assert ran == ["E/v/s1", "E/v/s2", "E/v/s2", "E/v/s3"]  # s2 again (unfinished), then the later one
    assert clocks == {"E/v/s1": {"before": 31.0, "after": 49.0}, "E/v/s2": {"before": 33.0}}  # s2 was cut short
    # Each timing is saved (clocks.json written) as soon as it is made, before the next run starts.
    assert [json.loads(x) for x in saves] == [
        {"E/v/s1": {"before": 31.0}},
        {"E/v/s1": {"before": 31.0, "after": 49.0}},
        {"E/v/s1": {"before": 31.0, "after": 49.0}, "E/v/s2": {"before": 33.0}},
    ]


def test_run_sweep_keeps_a_resumed_runs_first_timing_and_times_a_restarted_one_again(monkeypatch, tmp_path):
    """A run cut short by a stop resumes in a later session: its clock stays the timing from before it
    started (the new one is listed under "resumed"); one with no checkpoint (a fresh machine) starts
    again, and so is timed again."""
    from herkit.runtime.rundir import RunDir

    class Run:
        def __init__(self, seed):
            self.variant, self.seed, self.name, self.done = "v", seed, f"E/v/s{seed}", False
            self.state, self.message, self.out = "", "", tmp_path / f"s{seed}"

        def finished(self):
            return self.done

    runs = [Run(1), Run(2), Run(3)]
    for run in (runs[0], runs[2]):  # s1 and s3 left a checkpoint; s2 did not
        RunDir(run.out).latest().parent.mkdir(parents=True)
        RunDir(run.out).latest().write_bytes(b"x")
    spec = type("Spec", (), {"runs": runs, "out": tmp_path, "spec_path": tmp_path / "s.toml", "log": print})
    monkeypatch.setattr(time_to_solve.sweep, "load", lambda path, log: spec)
    monkeypatch.setattr(time_to_solve.sweep, "Sweep", lambda runs, *a: type("S", (), {"runs": runs})())
    monkeypatch.setattr(time_to_solve.sweep, "run", lambda single: setattr(single.runs[0], "done", True) or 0)
    clocks = {"E/v/s1": {"before": 30.0}, "E/v/s2": {"before": 31.0}}
    timings = iter([70.0, 71.0, 72.0, 73.0, 74.0, 75.0])
    time_to_solve.run_sweep(
        tmp_path / "s.toml", clocks, "FetchPush-v4", lambda: None, set(), clock=lambda env, seed: next(timings)
    )  # fmt: skip
    assert clocks == {
        "E/v/s1": {"before": 30.0, "resumed": [70.0], "after": 71.0},
        "E/v/s2": {"before": 72.0, "after": 73.0},
        "E/v/s3": {"before": 74.0, "started_earlier": True, "after": 75.0},  # its first timing is elsewhere
    }
    assert time_to_solve.clock_seconds(clocks["E/v/s1"]) == 50.5  # before and after, not the resumption


def test_merging_a_resumed_runs_clocks_keeps_its_first_parts_timing():
    committed = {"E/v/s2": {"before": 52.5}, "E/v/s3": {"before": 40.0}, "E/v/s9": {"before": 1.0, "after": 2.0}}
    new = {
        "E/v/s2": {"before": 48.0, "started_earlier": True, "after": 63.8},  # resumed through another -o file
        "E/v/s3": {"before": 45.0, "after": 47.0},  # started again from scratch: its own timings
        "E/v/s4": {"before": 50.0, "started_earlier": True},  # nothing committed to merge with: kept as is
    }
    merged = time_to_solve.merge_clocks(committed, new, ["E/v/s2", "E/v/s3", "E/v/s4"])
    assert merged == {
        "E/v/s2": {"before": 52.5, "resumed": [48.0], "after": 63.8},
        "E/v/s3": {"before": 45.0, "after": 47.0},
        "E/v/s4": {"before": 50.0, "started_earlier": True},
        "E/v/s9": {"before": 1.0, "after": 2.0},  # keys not named are left alone
    }
    assert time_to_solve.clock_seconds(merged["E/v/s2"]) == pytest.approx((52.5 + 63.8) / 2)
    twice = time_to_solve.merge_clocks(merged, {"E/v/s2": {"before": 70.0, "started_earlier": True}}, ["E/v/s2"])
    assert twice["E/v/s2"] == {"before": 52.5, "resumed": [48.0, 70.0]}  # a second resume, not yet finished
    assert committed["E/v/s2"] == {"before": 52.5}  # the committed dict itself is not changed


def test_the_median_rows_wall_steps_and_sb3_epochs_count_a_failure_as_later_than_any_solve():
    # seeds 1-5 solve at epochs 4, 5, 6 and two never do (budget 10): the middle seed of the five is a
    # solve at 6, where the solved seeds alone (4, 5, 6) would put the median at 5
    runs = {"base": {s: rows(solved_at(e)) for s, e in enumerate([4, 5, 6, 11, 11], 1)}}
    clocks = {"base": {s: 10.0 for s in range(1, 6)}}  # an SB3 epoch of 10 s: one herkit epoch
    base = time_to_solve.analyse(runs, clocks, "base", 10)["variants"]["base"]
    assert base["median_wall_0.9_s"] == 50.0 and base["median_wall_0.9_s_with_failures"] == 60.0
    assert base["median_sb3_epochs_0.9_with_failures"] == 6.0
    assert "| **base** | median | 6 | 6 (2 failed, as epoch 11) | - | 1.0 | 6.0 | | |" in time_to_solve.table(
        {"variants": {"base": base}, "baseline": "base"}
    )
    most_fail = {"base": {s: rows(solved_at(e)) for s, e in enumerate([4, 11, 11], 1)}}
    base = time_to_solve.analyse(most_fail, {}, "base", 10)["variants"]["base"]
    assert base["median_wall_0.9_s_with_failures"] is None and base["median_wall_0.9_s"] == 40.0
    assert "| median | never | 11 (2 failed, as epoch 11) | - | never | - | | |" in time_to_solve.table(
        {"variants": {"base": base}, "baseline": "base"}
    )
    running = {"base": {1: rows(solved_at(4)), 2: rows([0.1])}}  # seed 2 unfinished: not a failure
    base = time_to_solve.analyse(running, {}, "base", 10, frozenset({("base", 2)}))["variants"]["base"]
    assert base["median_wall_0.9_s_with_failures"] == 40.0
    # a seed that solved without a clock (a run made elsewhere) is left out of the SB3 epochs, not failed
    runs = {"base": {s: rows(solved_at(e)) for s, e in enumerate([4, 5, 6, 7, 11], 1)}}
    clocks = {"base": {s: 10.0 for s in range(2, 6)}}
    base = time_to_solve.analyse(runs, clocks, "base", 10)["variants"]["base"]
    assert base["median_sb3_epochs_0.9_with_failures"] == 6.5 and base["median_wall_0.9_s_with_failures"] == 60.0


def test_a_curve_is_cut_at_its_first_epoch_at_the_level_itself():
    assert time_to_solve.to_solve([0.2, 0.9, 0.95]) == [0.2, 0.9]  # 0.9 counts as solved, not only above it
    assert time_to_solve.to_solve([0.2, 0.5]) == [0.2, 0.5]  # never solved: the whole curve


def test_mean_success_is_compared_over_the_shorter_run_of_a_pair():
    # The baseline solves at epoch 2; over epochs 1-2 the variant (.6, .6) is ahead of it (0, .95: .475).
    # Over its own six epochs (mean .358) it would be behind: the comparison stops at the shorter run.
    base = {s: [0.0, 0.95] for s in range(1, 6)}
    fast = paired(base, {s: [0.6, 0.6, 0.0, 0.0, 0.0, 0.95] for s in range(1, 6)}, budget=10)
    assert fast["paired"]["pairs_with_lower_mean"] == 0


def test_an_unfinished_run_that_already_solved_counts_in_the_medians():
    runs = {"base": {1: rows(solved_at(4)), 2: rows(solved_at(5)), 3: rows(solved_at(6)), 4: rows([0.2, 0.95])}}
    base = time_to_solve.analyse(runs, {}, "base", 10, frozenset({("base", 4)}))["variants"]["base"]
    assert base["unfinished"] == [4]  # stopped by hand after its solve: still a solve at epoch 2
    assert base["median_epoch_0.9_with_failures"] == 4.5 and base["median_epoch_0.5_with_failures"] == 4.5


def test_the_ranges_span_the_seeds_and_each_level_fails_on_its_own():
    out = analyse([7, 7, 8, 8, 9], [7, 7, 8, 8, 9])["variants"]["fast"]
    assert out["range_epoch_0.9"] == [7, 9] and out["range_wall_0.9_s"] == [35.0, 45.0]
    half = time_to_solve.analyse({"base": {1: rows([0.6] * 10)}}, {}, "base", 10)["variants"]["base"]
    assert (half["failed_0.5"], half["failed_0.9"]) == (0, 1)  # at 0.6 for the whole budget


def test_the_table_puts_each_level_and_the_mean_in_its_column_and_says_the_verdict():
    out = time_to_solve.analyse({"base": {1: rows([0.2, 0.6, 0.95, 0.1])}}, {}, "base", 10)
    assert "| base | 1 | 2 | 3 | - | 0.5 | - | - | 0.583 |" in time_to_solve.table(out)  # mean of .2, .6, .95
    text = time_to_solve.table(analyse([6, 7, 8, 9, 10], [8, 9, 10, 10, 10]))
    assert "over seeds 1, 2, 3, 4, 5: median epoch to 0.9 10 against 8, 0 against 0 failed" in text
    assert "median epoch to 0.9 at most 1 later: NO, no more seeds failing 0.9: yes" in text
    assert text.endswith("-> stays opt-in")
    assert time_to_solve.table(analyse([6, 7, 8, 9, 10], [6, 7, 8, 9, 10])).endswith("-> may become the default")


def test_a_variant_with_no_finished_pair_passes_no_check():
    runs = {"base": {1: rows(solved_at(4))}, "new": {1: rows([0.1])}}  # its one run still going
    new = time_to_solve.analyse(runs, {}, "base", 10, frozenset({("new", 1)}))["variants"]["new"]
    checks = new["protocol"]["checks"]
    assert not any(checks.values())  # 0 failures against 0 and 0 lower pairs pass nothing without a pair


def test_mean_over_time_weights_each_test_by_its_epochs_length():
    # Equal epochs, cut at an epoch's end: the plain epoch mean.
    assert time_to_solve.mean_over_time([0.2, 0.4, 0.9], [1.0, 2.0, 3.0], 3.0) == pytest.approx(0.5)
    # Unequal: the first epoch lasts 3 of the 4, so its 0.0 weighs three times the 0.8 (not (0 + .8) / 2).
    assert time_to_solve.mean_over_time([0.0, 0.8], [3.0, 4.0], 4.0) == pytest.approx(0.2)
    # Cut inside an epoch: that epoch counts up to the cut; later tests not at all.
    assert time_to_solve.mean_over_time([0.0, 1.0, 1.0], [2.0, 4.0, 6.0], 3.0) == pytest.approx(1 / 3)


def sb3_analysis(base_epochs, variant_epochs, variant_epoch_s, untimed=()):
    """Baseline epochs of 10 s, the variant's of ``variant_epoch_s``; a clock (SB3 epoch) of 10 s for
    every run but the baseline's seeds in ``untimed``; the variant judged in SB3 epochs."""
    runs = {
        "base": {seed: rows(solved_at(e, 30)) for seed, e in enumerate(base_epochs, 1)},
        "cheap": {seed: rows(solved_at(e, 30), epoch_s=variant_epoch_s) for seed, e in enumerate(variant_epochs, 1)},
    }
    clocks = {v: {s: 10.0 for s in seeds if v == "cheap" or s not in untimed} for v, seeds in runs.items()}
    return time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"}))["variants"]["cheap"]


def test_a_cost_lever_is_judged_in_sb3_epochs_not_epochs():
    # 3 epochs later on every seed, but each epoch half as long: a median 6.5 SB3 epochs against 10.
    cheap = sb3_analysis([10, 10, 11, 9, 9], [13, 13, 14, 12, 12], 5.0)
    assert cheap["paired"]["unit"] == "sb3_epochs" and cheap["protocol"]["unit"] == "sb3_epochs"
    assert cheap["paired"]["median_sb3_epochs_0.9"] == [6.5, 10.0]  # 13 x 5 s / 10 s against 10 x 10 s / 10 s
    assert cheap["paired"]["differences"][1]["sb3_epochs_0.9"] == pytest.approx(6.5 - 10.0)
    assert "median epoch to 0.9 at most 1 later" not in cheap["protocol"]["checks"]  # not applied to it
    assert cheap["protocol"]["may_become_default"]
    judged_in_epochs = analyse([10, 10, 11, 9, 9], [13, 13, 14, 12, 12], budget=30)["variants"]["fast"]["protocol"]
    assert not judged_in_epochs["checks"]["median epoch to 0.9 at most 1 later"]  # the same runs, per epoch
    dear = sb3_analysis([10, 10, 11, 9, 9], [13, 13, 14, 12, 12], 8.0)  # 10.4 SB3 epochs against 10
    assert dear["paired"]["median_sb3_epochs_0.9"] == [pytest.approx(10.4), 10.0]
    assert not dear["protocol"]["checks"]["median SB3 epochs to 0.9 no more"]
    assert not dear["protocol"]["may_become_default"]


def test_in_sb3_epochs_a_failure_ranks_last_and_a_pair_needs_both_clocks():
    # Seeds 4 and 5 of the variant never solve (budget 30): its median is on a failure, whatever the rest.
    failing = sb3_analysis([10, 10, 11, 9, 9], [2, 2, 2, 99, 99], 5.0)
    assert failing["paired"]["median_sb3_epochs_0.9"] == [1.0, 10.0] and failing["paired"]["failed_0.9"] == [2, 0]
    assert failing["protocol"]["checks"]["median SB3 epochs to 0.9 no more"]
    assert not failing["protocol"]["checks"]["no more seeds failing 0.9"]
    worse = sb3_analysis([10, 10, 11, 9, 9], [2, 2, 99, 99, 99], 5.0)
    assert worse["paired"]["median_sb3_epochs_0.9"] == [None, 10.0]  # the median falls on a failure
    assert not worse["protocol"]["checks"]["median SB3 epochs to 0.9 no more"]
    both = sb3_analysis([10, 10, 99, 99, 99], [2, 2, 99, 99, 99], 5.0)  # both medians on a failure: a tie
    assert both["paired"]["median_sb3_epochs_0.9"] == [None, None]
    assert both["protocol"]["checks"]["median SB3 epochs to 0.9 no more"]
    theirs = sb3_analysis([10, 10, 99, 99, 99], [2, 2, 2, 99, 99], 5.0)  # only the baseline's on a failure
    assert theirs["protocol"]["checks"]["median SB3 epochs to 0.9 no more"]
    level = sb3_analysis([10] * 5, [20] * 5, 5.0)  # twice the epochs at half the cost: 10.0 against 10.0
    assert level["paired"]["median_sb3_epochs_0.9"] == [10.0, 10.0]
    assert level["protocol"]["checks"]["median SB3 epochs to 0.9 no more"]
    untimed = sb3_analysis([10, 10, 11, 9, 9], [13, 13, 14, 12, 12], 5.0, untimed=(1,))
    assert untimed["paired"]["seeds"] == [2, 3, 4, 5]  # the baseline's seed 1 has no clock: no pair
    assert not untimed["protocol"]["checks"]["5 paired seeds with clocks"]


def test_in_sb3_epochs_mean_success_is_compared_over_the_time_both_runs_have():
    # Per epoch the variant is lower (.15 against .31 over the 4 epochs both have); per SB3 epoch it is
    # higher: its epochs last 0.2 SB3 epochs, so over the 2.2 it took (0.0 for 0.4, 0.3 for 1.6, 0.95 for
    # 0.2: .305) the baseline stood at 0.1.
    runs = {
        "base": {s: rows([0.1, 0.1, 0.1, 0.95]) for s in range(1, 6)},
        "cheap": {s: rows([0.0, 0.0] + [0.3] * 8 + [0.95], epoch_s=2.0) for s in range(1, 6)},
    }
    clocks = {v: {s: 10.0 for s in range(1, 6)} for v in runs}
    per_epoch = time_to_solve.analyse(runs, clocks, "base", 30)["variants"]["cheap"]
    assert per_epoch["paired"]["pairs_with_lower_mean"] == 5
    in_time = time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"}))["variants"]["cheap"]
    assert in_time["paired"]["pairs_with_lower_mean"] == 0
    runs["cheap"][1] = rows([0.0] * 10 + [0.95], epoch_s=2.0)  # seed 1 lower in time too: 0.95 x 0.2 / 2.2 = .086
    in_time = time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"}))["variants"]["cheap"]
    assert in_time["paired"]["pairs_with_lower_mean"] == 1


def test_the_table_says_a_cost_levers_verdict_is_in_sb3_epochs():
    runs = {
        "base": {s: rows(solved_at(e, 30)) for s, e in enumerate([10, 10, 11, 9, 9], 1)},
        "cheap": {s: rows(solved_at(e, 30), epoch_s=5.0) for s, e in enumerate([13, 13, 14, 12, 12], 1)},
    }
    clocks = {v: {s: 10.0 for s in range(1, 6)} for v in runs}
    text = time_to_solve.table(time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"})))
    assert (
        "cheap vs base (in SB3 epochs, over seeds 1, 2, 3, 4, 5 with clocks: median SB3 epochs to 0.9 6.5 "
        "against 10.0, 0 against 0 failed, mean success (over SB3 epochs) lower in 0): median SB3 epochs to 0.9 "
        "no more: yes"
    ) in text
    assert text.rstrip().endswith("-> may become the default")


def test_in_sb3_epochs_only_finished_runs_pair():
    runs = {
        "base": {s: rows(solved_at(10, 30)) for s in range(1, 6)},
        "cheap": {s: rows(solved_at(12, 30), epoch_s=5.0) for s in range(1, 6)},
    }
    clocks = {v: {s: 10.0 for s in range(1, 6)} for v in runs}
    del clocks["cheap"][2]  # the variant's seed 2 has no clock; its seed 3 is still going
    out = time_to_solve.analyse(runs, clocks, "base", 30, frozenset({("cheap", 3)}), in_sb3_epochs=frozenset({"cheap"}))
    assert out["variants"]["cheap"]["paired"]["seeds"] == [1, 4, 5]


def test_in_sb3_epochs_each_run_is_timed_by_its_own_clock_and_cut_at_its_solve():
    # The variant's machine ran at half the speed (a clock of 20 s): its 30 s of wall are 1.5 SB3 epochs,
    # over which it averaged .483 against the baseline's .30, so it is not lower. In raw wall seconds, or
    # with one clock for both runs, it would be (.25 against .46).
    runs = {
        "base": {s: rows([0.3, 0.3, 0.3, 0.95], epoch_s=5.0) for s in range(1, 6)},
        "cheap": {s: rows([0.0, 0.5, 0.95]) for s in range(1, 6)},
    }
    clocks = {"base": {s: 10.0 for s in range(1, 6)}, "cheap": {s: 20.0 for s in range(1, 6)}}
    judged = time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"}))["variants"]["cheap"]
    assert judged["paired"]["pairs_with_lower_mean"] == 0
    # A run that went on past its 0.9 (made elsewhere) is cut there: up to its 2 SB3 epochs it averaged
    # .575 against .5; its later zeros (which would give .29) do not count.
    runs = {
        "base": {s: rows([0.5, 0.5, 0.5, 0.95]) for s in range(1, 6)},
        "cheap": {s: rows([0.2, 0.95, 0.0, 0.0, 0.0]) for s in range(1, 6)},
    }
    clocks = {v: {s: 10.0 for s in range(1, 6)} for v in runs}
    judged = time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"}))["variants"]["cheap"]
    assert judged["paired"]["pairs_with_lower_mean"] == 0


@pytest.mark.parametrize("lower, passes", [(3, True), (4, False)])
def test_in_sb3_epochs_mean_success_may_be_lower_in_three_pairs_and_a_tie_is_not_lower(lower, passes):
    runs = {
        "base": {s: rows([0.5, 0.95]) for s in range(1, 6)},  # the other pairs: the same curve, a tie
        "cheap": {s: rows([0.4 if s <= lower else 0.5, 0.95]) for s in range(1, 6)},
    }
    clocks = {v: {s: 10.0 for s in range(1, 6)} for v in runs}
    judged = time_to_solve.analyse(runs, clocks, "base", 30, in_sb3_epochs=frozenset({"cheap"}))["variants"]["cheap"]
    assert judged["paired"]["pairs_with_lower_mean"] == lower
    assert judged["protocol"]["checks"]["mean success (over SB3 epochs) lower in at most 3 pairs"] is passes


def test_the_sb3_epochs_to_0_9_split_into_stepping_updates_and_the_rest():
    def timed(curve, env_s, learner_s, epoch_s=10.0):
        return [{**row, "time/env_s": env_s, "time/learner_s": learner_s} for row in rows(curve, epoch_s)]

    runs = {
        "base": {
            1: timed([0.2, 0.95, 0.99], 4.0, 5.0),  # cut at epoch 2: 8 s stepping, 10 s updating, 2 s the rest
            2: timed([0.2, 0.2, 0.95], 2.0, 6.0),  # 6, 18, 6
            3: timed([0.2, 0.2], 1.0, 1.0),  # never got there: not counted
            4: rows([0.95]),  # no timers (a run made elsewhere): not counted
        }
    }
    clocks = {"base": {1: 2.0, 2: 2.0, 3: 2.0, 4: 2.0}}
    base = time_to_solve.analyse(runs, clocks, "base", 30)["variants"]["base"]
    assert base["seeds"][1]["phases_sb3_epochs_0.9"] == {"env stepping": 4.0, "updates": 5.0, "the rest": 1.0}
    assert base["seeds"][2]["phases_sb3_epochs_0.9"] == {"env stepping": 3.0, "updates": 9.0, "the rest": 3.0}
    assert base["seeds"][3]["phases_sb3_epochs_0.9"] is None and base["seeds"][4]["phases_sb3_epochs_0.9"] is None
    assert base["median_phases_sb3_epochs_0.9"] == {"env stepping": 3.5, "updates": 7.0, "the rest": 2.0}
    text = time_to_solve.table(time_to_solve.analyse(runs, clocks, "base", 30))
    assert "- base: env stepping 3.5, updates 7.0, the rest 2.0" in text
    untimed = time_to_solve.analyse(runs, {}, "base", 30)["variants"]["base"]  # no clock, no split
    assert untimed["median_phases_sb3_epochs_0.9"] is None

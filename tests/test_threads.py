"""The learner's thread count: chosen each epoch by timing (unset ``threads``), or fixed."""

import pytest

from herkit.lab.bitwise import compare
from herkit.runtime.threads import ThreadChooser
from tests.conftest import column, rows, run_herkit


def epoch(chooser, seconds, cycles=4, updates=40):
    """One epoch: the count of each update, per cycle, the updates taking ``seconds[count]`` each
    (a dict, or a function of the update's index and count)."""
    used = []
    for cycle in range(cycles):
        counts = []
        for update in range(updates):
            threads = chooser.for_update(cycle, update, updates)
            taken = seconds(update, threads) if callable(seconds) else seconds[threads]
            chooser.timed(cycle, update, updates, taken)
            counts.append(threads)
        used.append(counts)
    return used


def test_each_epoch_times_five_updates_with_each_count_and_keeps_the_faster():
    chooser = ThreadChooser(None, 2)
    # a shared machine: one thread is faster, so the rest of the epoch runs on one
    shared = epoch(chooser, {2: 0.05, 1: 0.03})
    assert shared[0] == [2] * 40 and shared[1] == [2] * 5 + [1] * 35 and shared[2:] == [[1] * 40] * 2
    assert chooser.choice == 1
    # the machine goes quiet: the next epoch probes again and goes back to both cores
    quiet = epoch(chooser, {2: 0.02, 1: 0.03})
    assert quiet[0] == [1] * 40 and quiet[1] == [2] * 5 + [1] * 5 + [2] * 30 and chooser.choice == 2
    epoch(chooser, {2: 0.05, 1: 0.03})
    assert chooser.choice == 1
    assert epoch(chooser, {2: 0.03, 1: 0.03})[-1] == [2] * 40  # a tie goes to the cores, from one thread too
    # one interrupted update does not decide: the median of each five does
    spike = epoch(ThreadChooser(None, 2), lambda update, n: 1.0 if update == 0 else {2: 0.02, 1: 0.03}[n])
    assert spike[-1] == [2] * 40


def test_a_fixed_count_one_core_or_few_updates_never_probe():
    assert epoch(ThreadChooser(1, 2), {1: 0.05, 2: 0.01}) == [[1] * 40] * 4
    assert epoch(ThreadChooser(2, 2), {1: 0.01, 2: 0.05}) == [[2] * 40] * 4
    assert epoch(ThreadChooser(None, 1), {1: 0.05}) == [[1] * 40] * 4
    # 10 updates a cycle: a probe of 5 + 5 would leave none at the chosen count; 11 probe
    assert epoch(ThreadChooser(None, 2), {2: 0.05, 1: 0.01}, updates=10) == [[2] * 10] * 4
    assert epoch(ThreadChooser(None, 2), {2: 0.05, 1: 0.01}, updates=11)[1] == [2] * 5 + [1] * 6


def test_running_sets_torch_s_count_and_times_the_probe_s_updates(monkeypatch):
    """The context manager the learner's loop uses: what it sets and what it times decide the choice."""
    import herkit.runtime.threads as threads

    state = {"threads": 2, "now": 0.0, "set": []}

    def set_num_threads(n):
        state["threads"] = n
        state["set"].append(n)

    monkeypatch.setattr(threads.torch, "get_num_threads", lambda: state["threads"])
    monkeypatch.setattr(threads.torch, "set_num_threads", set_num_threads)
    monkeypatch.setattr(threads.time, "perf_counter", lambda: state["now"])
    chooser = ThreadChooser(None, 2)
    for cycle in range(3):
        for update in range(40):
            with chooser.running(cycle, update, 40):
                state["now"] += {2: 0.05, 1: 0.03}[state["threads"]]  # the update, at the count now set
    assert state["set"] == [1]  # two threads until the probe's 6th update; one from then on (the faster)
    assert chooser.choice == 1 and chooser.samples == {2: [pytest.approx(0.05)] * 5, 1: [pytest.approx(0.03)] * 5}


@pytest.mark.integration
def test_the_thread_count_changes_no_number(tmp_path, monkeypatch):
    """What the adaptive count relies on: on this machine torch's kernels give the same numbers with 1
    and 2 threads, at the recipe's layer sizes; the run that chose its count per epoch equals both."""
    monkeypatch.setenv("HERKIT_CORES", "2")  # the auto run probes 2 threads against 1 on a larger machine too
    args = ("--env", "FetchReach-v4", "--epochs", "1", "--cycles", "2", "--batches-per-cycle", "12",
            "--test-rollouts", "2", "--buffer-size", "5000", "--device", "cpu", "--seed", "5")  # fmt: skip
    for algo in ("td3", "tqc"):
        for name, extra in (("one", ("--threads", "1")), ("two", ("--threads", "2")), ("auto", ())):
            r = run_herkit("train", *args, "--algo", algo, *extra, "--out", str(tmp_path / f"{algo}-{name}"))
            assert r.returncode == 0, r.stderr
        assert compare(tmp_path / f"{algo}-one", tmp_path / f"{algo}-two") == [], algo
        assert compare(tmp_path / f"{algo}-one", tmp_path / f"{algo}-auto") == [], algo
    # the count each run's epoch ended on: a fixed one as set; the auto run's, the probe's choice
    assert column(tmp_path / "td3-one", "time/threads") == [1.0] and column(tmp_path / "td3-two", "time/threads") == [
        2.0
    ]
    assert set(column(tmp_path / "td3-auto", "time/threads")) <= {1.0, 2.0}
    assert "time/threads" in rows(tmp_path / "td3-auto", timing=True)[0]

"""herkit.lab.gripper_hold (issue 31): the gripper command read only while the object is lifted."""

import json

import numpy as np
import pytest

from herkit.lab import gripper_hold
from herkit.lab.gripper_hold import hold_commands, summarise


class Lift:
    """A stub PickAndPlace: the object's height at step t is 0.40 + 0.01 t (so 2 cm up from step 3 on,
    LIFTED being 0.02), the episode ends after ``ends`` steps if set."""

    def __init__(self, ends: int | None = None) -> None:
        self.t, self.ends, self.seeds = 0, ends, []

    def obs(self) -> dict:
        return {"achieved_goal": np.array([0.0, 0.0, 0.40 + 0.01 * self.t]), "t": self.t}

    def reset(self, seed: int) -> tuple:
        self.t = 0
        self.seeds.append(seed)
        return self.obs(), {}

    def step(self, action: np.ndarray) -> tuple:
        self.t += 1
        return self.obs(), -1.0, self.ends is not None and self.t >= self.ends, False, {}


def gripper_is_minus_t(obs: dict) -> np.ndarray:
    return np.array([0.0, 0.0, 0.0, -0.1 * obs["t"]])


@pytest.fixture
def stub_policy(monkeypatch):
    """main() loads a policy whose gripper command is -0.1 t, 6 steps an episode, on the Lift stub."""

    class Spec:
        horizon, env_kwargs = 6, {}

    class Policy:
        env_id, spec = "stub", Spec()

        def __call__(self, obs: dict) -> np.ndarray:
            return gripper_is_minus_t(obs)

    monkeypatch.setattr(gripper_hold, "load_policy", lambda path: Policy())
    monkeypatch.setattr(gripper_hold, "make_env", lambda env_id, kwargs: Lift())


def test_the_command_is_read_at_the_steps_whose_observation_has_the_object_up():
    env = Lift()
    holds = hold_commands(env, gripper_is_minus_t, horizon=6, episodes=2, seed=50)
    # heights 0.40 .. 0.45 at steps 0-5: more than 2 cm up at 3, 4, 5 (0.02 above at step 2 is not above)
    assert holds.tolist() == pytest.approx([-0.3, -0.4, -0.5] * 2)
    assert env.seeds == [50, 51]
    ended = hold_commands(Lift(ends=4), gripper_is_minus_t, horizon=6, episodes=1, seed=0)
    assert ended.tolist() == pytest.approx([-0.3])  # the env ended the episode after step 3


def test_the_summary_gives_the_share_at_the_bound_and_nothing_for_a_policy_that_never_lifts():
    out = summarise(np.array([-1.0, -0.9995, -0.5, 0.2]), episodes=3, seed=7)
    assert out == {"episodes": 3, "seed": 7, "lifted_steps": 4, "mean": pytest.approx(-0.574875),
                   "median": pytest.approx(-0.74975), "share_at_bound": 0.5}  # fmt: skip
    assert summarise(np.array([]), episodes=3, seed=7) == {"episodes": 3, "seed": 7, "lifted_steps": 0}


def test_json_keeps_the_file_s_other_policies(tmp_path, stub_policy):
    out = tmp_path / "hold.json"
    out.write_text(json.dumps({"other/policy.pt": {"lifted_steps": 0}}))
    assert gripper_hold.main(["a/policy.pt", "--episodes", "1", "--json", str(out)]) == 0
    saved = json.loads(out.read_text())
    assert saved["other/policy.pt"] == {"lifted_steps": 0}
    assert saved["a/policy.pt"]["lifted_steps"] == 3 and saved["a/policy.pt"]["mean"] == pytest.approx(-0.4)


class RisingStarts(Lift):
    """Lift, but episode i starts 10 cm higher than episode i - 1 (the block's start is per episode), and
    the time limit truncates after ``truncates`` steps if set."""

    def __init__(self, truncates: int | None = None) -> None:
        super().__init__()
        self.episode, self.truncates = -1, truncates

    def obs(self) -> dict:
        return {"achieved_goal": np.array([0.0, 0.0, 0.40 + 0.1 * self.episode + 0.01 * self.t]), "t": self.t}

    def reset(self, seed: int) -> tuple:
        self.episode += 1
        return super().reset(seed)

    def step(self, action: np.ndarray) -> tuple:
        obs, reward, terminated, _, info = super().step(action)
        return obs, reward, terminated, self.truncates is not None and self.t >= self.truncates, info


def test_each_episode_is_measured_from_its_own_start_and_ends_where_the_env_truncates_it():
    holds = hold_commands(RisingStarts(), gripper_is_minus_t, horizon=6, episodes=2, seed=0)
    assert holds.tolist() == pytest.approx([-0.3, -0.4, -0.5] * 2)  # not every step of episode 2
    truncated = hold_commands(RisingStarts(truncates=4), gripper_is_minus_t, horizon=6, episodes=1, seed=0)
    assert truncated.tolist() == pytest.approx([-0.3])


def test_a_command_at_the_bound_s_threshold_counts_as_at_the_bound():
    assert summarise(np.array([-0.999, -0.5]), episodes=1, seed=0)["share_at_bound"] == 0.5


def test_json_replaces_a_policy_s_old_entry(tmp_path, stub_policy):
    out = tmp_path / "hold.json"
    out.write_text(json.dumps({"a/policy.pt": {"lifted_steps": 0}}))
    assert gripper_hold.main(["a/policy.pt", "--episodes", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["a/policy.pt"]["lifted_steps"] == 3  # the rerun's numbers

import pickle
import warnings

import numpy as np
import pytest
import torch

from herkit import load_policy
from herkit.agents.networks import Actor
from herkit.agents.normalizer import InputNormalizer
from herkit.agents.policy import Policy
from herkit.core.envs import EnvSpec
from herkit.runtime import checkpoint
from herkit.runtime.checkpoint import CheckpointError

SPEC = EnvSpec("FetchReach-v4", 10, 3, 4, 1.0, 50)


def make_policy(seed=0):
    torch.manual_seed(seed)
    norm = InputNormalizer(10, 3, 200.0, 0.01, 5.0)
    rng = np.random.default_rng(seed)
    norm.update(rng.normal(size=(100, 10)), rng.normal(size=(100, 3)))
    return Policy(Actor(13, 4, 32, 2, 1.0), norm, SPEC, torch.device("cpu"))


def obs_batch(n=8, seed=1):
    rng = np.random.default_rng(seed)
    return {
        "observation": rng.normal(size=(n, 10)).astype(np.float32),
        "achieved_goal": rng.normal(size=(n, 3)).astype(np.float32),
        "desired_goal": rng.normal(size=(n, 3)).astype(np.float32),
    }


def test_round_trip_gives_identical_actions(tmp_path):
    policy = make_policy()
    checkpoint.save(tmp_path / "ckpt" / "latest.pt", {"policy": policy.state_dict()})
    loaded = load_policy(tmp_path / "ckpt" / "latest.pt")
    obs = obs_batch()
    assert np.array_equal(loaded(obs), policy(obs))
    single = {k: v[0] for k, v in obs.items()}
    assert loaded(single).shape == (4,) and np.array_equal(loaded(single), policy(single))
    assert np.allclose(loaded(single), policy(obs)[0], atol=1e-6)  # batch and single agree
    assert loaded.env_id == "FetchReach-v4"


def test_policy_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="expects observation dim 10"):
        make_policy()({"observation": np.zeros(25), "desired_goal": np.zeros(3)})


def write_two(tmp_path):
    path = tmp_path / "latest.pt"
    checkpoint.save(path, {"policy": make_policy(0).state_dict(), "tag": 1})
    checkpoint.save(path, {"policy": make_policy(1).state_dict(), "tag": 2})
    return path


def test_save_keeps_previous_and_manifest(tmp_path):
    path = write_two(tmp_path)
    assert checkpoint.load(path)["tag"] == 2
    assert checkpoint.load(tmp_path / "latest.prev.pt")["tag"] == 1


def test_truncated_checkpoint_falls_back_to_previous(tmp_path):
    path = write_two(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.warns(UserWarning, match="using the previous checkpoint"):
        assert checkpoint.load(path)["tag"] == 1


def test_flipped_byte_is_detected(tmp_path):
    path = write_two(tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="does not match its recorded checksum"):
        assert checkpoint.load(path)["tag"] == 1


def test_both_bad_is_an_error(tmp_path):
    path = write_two(tmp_path)
    path.write_bytes(b"junk")
    (tmp_path / "latest.prev.pt").write_bytes(b"junk")
    with pytest.raises(CheckpointError, match="no usable checkpoint"):
        checkpoint.load(path)


def test_interrupted_write_leaves_previous_intact(tmp_path, monkeypatch):
    path = tmp_path / "latest.pt"
    checkpoint.save(path, {"tag": 1})

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError, match="No space left"):
        checkpoint.save(path, {"tag": 2})
    monkeypatch.undo()
    assert checkpoint.load(path)["tag"] == 1
    assert not list(tmp_path.glob("*.tmp"))


class Exploit:
    def __reduce__(self):
        return (print, ("pwned",))


def test_pickle_that_runs_code_is_refused(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"format_version": 1, "policy": Exploit()}, path)
    with pytest.raises(CheckpointError, match="refusing to load"):
        checkpoint.load(path)
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps(Exploit()))
    with pytest.raises(CheckpointError):
        checkpoint.load(raw)
    assert "pwned" not in capsys.readouterr().out


def test_other_format_version_says_why(tmp_path):
    path = tmp_path / "old.pt"
    torch.save({"format_version": 99, "herkit_version": "9.9"}, path)
    with pytest.raises(CheckpointError, match="format 99; this herkit .* reads format 1"):
        checkpoint.load(path)


def test_arrays_round_trip_without_pickle(tmp_path):
    arrays = {"a": np.arange(10, dtype=np.float32), "b": np.ones((2, 3))}
    sha = checkpoint.save_arrays(tmp_path / "buf.npz", arrays)
    out = checkpoint.load_arrays(tmp_path / "buf.npz", sha)
    assert np.array_equal(out["a"], arrays["a"]) and np.array_equal(out["b"], arrays["b"])
    with pytest.raises(CheckpointError, match="checksum"):
        checkpoint.load_arrays(tmp_path / "buf.npz", "0" * 64)
    with warnings.catch_warnings():
        np.savez(tmp_path / "obj.npz", o=np.array([object()], dtype=object))
    with pytest.raises(CheckpointError):
        checkpoint.load_arrays(tmp_path / "obj.npz")


def test_the_manifest_vouches_for_its_own_files_only_and_accepts_any_digest_it_recorded(tmp_path):
    checkpoint.save(tmp_path / "latest.pt", {"progress": {"epoch": 1}, "w": torch.ones(2)})
    beside = tmp_path / "exported.pt"  # written beside the checkpoints by another writer (herkit export)
    torch.save({"format_version": checkpoint.FORMAT_VERSION, "w": torch.zeros(2)}, beside)
    assert torch.equal(checkpoint.load(beside)["w"], torch.zeros(2))  # not the manifest's: loads as it is
    # A new latest.pt renamed into place before the manifest named it: its pending digest vouches for it.
    checkpoint.save(tmp_path / "latest.pt", {"progress": {"epoch": 2}, "w": torch.ones(2) * 2})
    manifest = checkpoint._read_manifest(tmp_path)
    manifest["latest.pt.pending"] = manifest.pop("latest.pt")
    checkpoint._write_manifest(tmp_path, manifest)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback: the new file itself verifies
        assert checkpoint.load(tmp_path / "latest.pt")["progress"]["epoch"] == 2
    data = bytearray((tmp_path / "latest.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "latest.pt").write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="does not match its recorded checksum"):
        assert checkpoint.load(tmp_path / "latest.pt")["progress"]["epoch"] == 1

"""herkit: goal-conditioned RL with Hindsight Experience Replay (TD3, DDPG, SAC, TQC + HER).

The Python API (the command line calls the same functions)::

    import herkit

    run = herkit.train("FetchPush-v4", epochs=20, out="runs/push")   # any config field as a keyword
    run.rows, run.policy, run.path
    run = herkit.resume("runs/push", epochs=30)
    policy = herkit.load_policy("runs/push")                         # or an exported policy.pt
    herkit.register(herkit.Algo(...))                                # a learner of your own

Everything here is imported on first use, so that ``import herkit.core.config`` (or any light
module) does not pull in torch and gymnasium.

The package's layers (each imports only those below it; tests/test_layers.py checks it):
``core`` (config, registry, env spec and checks, files), ``agents`` (learners, networks, losses,
policy, normaliser, exploration), ``data`` (episodes, replay, HER, batches, demo sets), ``runtime``
(the API, trainer, rollouts, checkpoints, run directory, distributed, signals), ``lab`` (sweeps,
results, evaluation, rendering, recording and reading runs), and the CLI on top.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
__all__ = ["Algo", "Default", "Policy", "Run", "load_policy", "register", "resume", "train", "__version__"]

if TYPE_CHECKING:
    from herkit.agents.policy import Policy
    from herkit.core.registry import Algo, Default, register
    from herkit.runtime.api import Run, resume, train
    from herkit.runtime.policies import load_policy

_WHERE = {
    "Policy": "herkit.agents.policy",
    "Algo": "herkit.core.registry",
    "Default": "herkit.core.registry",
    "register": "herkit.core.registry",
    "Run": "herkit.runtime.api",
    "train": "herkit.runtime.api",
    "resume": "herkit.runtime.api",
    "load_policy": "herkit.runtime.policies",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'herkit' has no attribute {name!r}")

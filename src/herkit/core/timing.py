"""Wall-clock accounting of where an epoch's time goes (env, policy, sampling, learner, ...)."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager


class Timers:
    """Named stopwatches; ``with timers("env"): ...`` adds the block's seconds to "env"."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - start

    def pop(self) -> dict[str, float]:
        """The totals so far, and start again from zero."""
        out = dict(self.seconds)
        self.seconds.clear()
        return out

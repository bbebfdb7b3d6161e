"""Ctrl-C and SIGTERM as a request to stop at the next cycle boundary, after a checkpoint.

The command line installs the handlers (:func:`stop_on_signals`) and hands the trainer the
:class:`StopRequest` they set; a script that calls ``Trainer.run()`` without one gets Python's
usual KeyboardInterrupt instead.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any


@dataclass
class StopRequest:
    """The signal that asked the run to stop (None: nobody asked)."""

    signum: int | None = None


class Interrupted(Exception):
    """Stopped by SIGINT / SIGTERM after writing a checkpoint."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextmanager
def stop_on_signals(echo: Callable[[str], None] = print) -> Iterator[StopRequest]:
    """SIGINT / SIGTERM set the request; a second Ctrl-C stops at once (KeyboardInterrupt)."""
    request = StopRequest()

    def handler(signum: int, frame: Any) -> None:
        if request.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        request.signum = signum
        echo(f"\n{signal.Signals(signum).name}: finishing this cycle, then writing a checkpoint ...")

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield request
    finally:
        for s, h in old.items():
            signal.signal(s, h)

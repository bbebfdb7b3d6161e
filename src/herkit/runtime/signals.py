"""Ctrl-C and SIGTERM as a request to stop at the next cycle boundary, after a checkpoint.

``herkit.train`` / ``herkit.resume`` (and so the command line) install the handlers
(:func:`stop_on_signals`) and hand the trainer the :class:`StopRequest` they set; code that calls
``Trainer.run()`` without one gets Python's usual KeyboardInterrupt instead.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class StopRequest:
    """The signal that asked the run to stop (None: nobody asked)."""

    signum: int | None = None


class Interrupted(KeyboardInterrupt):
    """Stopped by SIGINT / SIGTERM after writing a checkpoint: a KeyboardInterrupt, as Ctrl-C is in Python,
    raised once the run is safe to resume (``announced``: the ranks of a relaunched run said so themselves)."""

    def __init__(self, signum: int, announced: bool = False) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum, self.announced = signum, announced
        self.run_dir: Path | None = None  # the run whose checkpoint was written


@contextmanager
def stop_on_signals(echo: Callable[[str], None] = print) -> Iterator[StopRequest]:
    """SIGINT / SIGTERM set the request; a second Ctrl-C stops at once (KeyboardInterrupt). Outside the
    main thread, where Python cannot take signals, the request is never set."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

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

"""herkit's error base class: every error a user should see as one line carries its exit status.

``herkit.cli`` prints ``herkit: error: MESSAGE`` and exits with ``exit_code`` for any of them,
without importing the modules that raise them.
"""

from __future__ import annotations

EXIT_FAULT, EXIT_USAGE, EXIT_SIGINT, EXIT_SIGTERM = 1, 2, 130, 143


class HerkitError(Exception):
    """A user-facing error. Subclasses set ``exit_code``: 2 for bad input (before any work), 1 for faults."""

    exit_code = EXIT_USAGE


class UsageError(HerkitError, ValueError):
    """A command-line mistake that no other module's error describes."""


class FaultError(HerkitError, RuntimeError):
    """Something failed while working (a non-finite loss, a dead worker); the last good checkpoint is kept."""

    exit_code = EXIT_FAULT


class TrainingError(FaultError):
    """Training stopped on a fault (a non-finite loss, a dead worker, a failed write); the last good
    checkpoint is kept."""

"""The errors of `companion demo` (part of the `CompanionError` family)."""

from __future__ import annotations

from companion.errors import CompanionError


class DemoError(CompanionError, RuntimeError):
    """Base of the demo's errors."""


class DemoInputError(DemoError, ValueError):
    """Bad input to `companion demo` (an option, the --out folder): exit 2, one line."""


class ProcessError(DemoError):
    """A process the demo started did not do its part: it did not start (no `listening on`
    line in time), exited early, exited with an error, or outlived its deadline. The message
    names the process and quotes its last line of output."""


class PhaseError(DemoError):
    """A phase could not go on (its process failed, an input it needs is missing): the phase
    is failed, its message in metrics.json, and the demo stops there."""

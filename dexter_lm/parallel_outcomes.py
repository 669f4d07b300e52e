"""What a parallel run reports besides results: a task that got none, a task that raised, a
backend that cannot run, a worker lost for good. Shared by the local pool
(:mod:`dexter_lm.parallel`) and the Ray backend (:mod:`dexter_lm.parallel_ray`), which import
it, not each other.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskFailed:
    """A task that got no result: ``reason`` is ``worker_lost`` or ``timeout``."""

    reason: str
    message: str
    attempts: int


class TaskError(RuntimeError):
    """The task function raised in a worker; the message holds the worker's traceback."""


class BackendError(RuntimeError):
    """The chosen backend cannot run here (ray not installed, no cluster at the address, a
    Ray instance that did not start); the CLI reports it as a message, not as a bug."""


class WorkerLost(RuntimeError):
    """A task whose worker died (or hung) on every attempt, for callers that cannot go on
    without its result; the CLI reports it as a message, not as a bug."""

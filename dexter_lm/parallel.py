"""Worker processes that survive a dead worker: every task ends in a result or a reason.

``multiprocessing.Pool`` loses the task of a worker that dies (``kill -9``, the kernel's
out-of-memory killer, a crash in C code): it starts a replacement and waits for the lost
result forever. :func:`run_tasks` gives each worker one task at a time over its own pipe and
waits on the pipes and the processes together, so it always knows which task a worker held:

- a worker that dies is noticed at once (its process sentinel fires); its task is run again
  on a fresh worker, ``retries`` times, then reported as :class:`TaskFailed` with the reason
  (``worker_lost``: the exit code or signal);
- a task that runs past ``task_timeout`` seconds (a hung or stopped worker) has its worker
  killed and is treated the same way (reason ``timeout``);
- an exception raised by the task function itself is not a lost worker: it stops the run and
  is raised again in the caller, as ``Pool`` does;
- workers ignore SIGINT: Ctrl-C interrupts the parent only, which then ends every worker and
  raises ``KeyboardInterrupt`` (with ``Pool`` the first Ctrl-C killed the workers, which were
  replaced, and the parent kept waiting). Workers also exit by themselves when the parent
  dies, so nothing is left running.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

POLL_S = 1.0  # how often an idle worker checks that its parent is still alive
logger = logging.getLogger(__name__)  # unconfigured, its warnings go to stderr


@dataclass(frozen=True)
class TaskFailed:
    """A task that got no result: ``reason`` is ``worker_lost`` or ``timeout``."""

    reason: str
    message: str
    attempts: int


class TaskError(RuntimeError):
    """The task function raised in a worker; the message holds the worker's traceback."""


class WorkerLost(RuntimeError):
    """A task whose worker died (or hung) on every attempt, for callers that cannot go on
    without its result; the CLI reports it as a message, not as a bug."""


def raise_lost(result: Any, what: str) -> Any:
    """``result`` unless it is a :class:`TaskFailed`, which becomes :class:`WorkerLost`."""
    if isinstance(result, TaskFailed):
        raise WorkerLost(
            f"{what}: {result.message} ({result.attempts} attempts); rerun the command (a "
            "worker killed by the system may have run out of memory)"
        )
    return result


def describe_exit(code: int | None) -> str:
    """``exit code 3`` / ``killed by SIGKILL`` for a process exit code."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _worker_main(conn: Connection, fn, initializer, initargs, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    if initializer is not None:
        initializer(*initargs)
    while True:
        if not conn.poll(POLL_S):
            if os.getppid() != parent:  # orphaned: the parent was killed
                return
            continue
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        index, task = msg
        try:
            reply = (index, True, fn(task))
        except BaseException as err:  # noqa: BLE001 - sent to the parent, which raises it
            reply = (index, False, f"{type(err).__name__}: {err}\n{traceback.format_exc()}")
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return


@dataclass
class _Slot:
    process: Any
    conn: Connection
    task: tuple[int, Any, int] | None = None  # (index, task, attempts so far)
    started: float = 0.0


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Iterable[Any],
    *,
    workers: int,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    start_method: str | None = None,
    task_timeout: float | None = None,
    retries: int = 1,
) -> Iterator[tuple[int, Any]]:
    """Run ``fn(task)`` for every task in ``workers`` processes; yield ``(index, result)`` in
    completion order, where ``result`` is ``fn``'s return value or a :class:`TaskFailed`.

    ``fn`` and ``initializer`` must be importable module-level functions (they are sent to
    spawned workers). Closing the generator early ends the workers.
    """
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    if retries < 0:
        raise ValueError(f"retries: must be >= 0, got {retries}")
    if task_timeout is not None and not task_timeout > 0:
        raise ValueError(f"task_timeout: must be > 0, got {task_timeout}")
    ctx = mp.get_context(start_method) if start_method else mp.get_context()
    queue: deque[tuple[int, Any, int]] = deque((i, t, 0) for i, t in enumerate(tasks))
    slots: list[_Slot] = []

    def start() -> _Slot:
        parent_end, child_end = ctx.Pipe()
        proc = ctx.Process(
            target=_worker_main,
            args=(child_end, fn, initializer, initargs, os.getpid()),
            daemon=True,
        )
        proc.start()
        child_end.close()
        slot = _Slot(proc, parent_end)
        slots.append(slot)
        return slot

    def end(slot: _Slot, kill: bool) -> None:
        if kill and slot.process.is_alive():
            slot.process.kill()
        slot.process.join(5)
        slot.conn.close()
        slots.remove(slot)

    def lost(slot: _Slot, reason: str, message: str) -> tuple[int, Any] | None:
        """The worker of ``slot`` is gone: requeue its task or return its failure."""
        assert slot.task is not None
        index, task, attempts = slot.task
        end(slot, kill=True)
        if attempts < retries:
            logger.warning("warning: %s; running it again on a fresh worker", message)
            queue.appendleft((index, task, attempts + 1))
            return None
        logger.warning("warning: %s again; giving up on it", message)
        return index, TaskFailed(reason, message, attempts + 1)

    try:
        for _ in range(min(workers, len(queue))):
            start()
        while queue or any(s.task is not None for s in slots):
            if not slots:
                start()
            for slot in [s for s in slots if s.task is None]:
                if not queue:
                    break
                slot.task = queue.popleft()
                slot.started = time.monotonic()
                try:
                    slot.conn.send(slot.task[:2])
                except (BrokenPipeError, OSError):
                    pass  # the worker just died: its sentinel reports it below
            busy = [s for s in slots if s.task is not None]
            timeout = None
            if task_timeout is not None:
                now = time.monotonic()
                timeout = max(0.0, min(s.started + task_timeout - now for s in busy))
            ready = set(wait([s.conn for s in busy] + [s.process.sentinel for s in busy], timeout))
            for slot in busy:
                out = None
                if slot.conn in ready or slot.process.sentinel in ready:
                    reply = None
                    try:
                        if slot.conn.poll():
                            reply = slot.conn.recv()
                    except (EOFError, OSError):
                        reply = None
                    if reply is not None:
                        index, ok, value = reply
                        slot.task = None
                        if not ok:
                            raise TaskError(f"task {index} failed in a worker: {value}")
                        yield index, value
                        continue
                    slot.process.join(1)
                    out = lost(
                        slot,
                        "worker_lost",
                        f"worker process {slot.process.pid} died "
                        f"({describe_exit(slot.process.exitcode)}) while running this task",
                    )
                elif task_timeout is not None and time.monotonic() - slot.started > task_timeout:
                    out = lost(
                        slot,
                        "timeout",
                        f"worker process {slot.process.pid} gave no result within "
                        f"{task_timeout:g} s; it was killed",
                    )
                else:
                    continue
                if out is not None:
                    yield out
                # replace the worker while there is work it could take
                if queue and len(slots) < workers:
                    start()
        for slot in list(slots):
            try:
                slot.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            end(slot, kill=False)
    finally:
        for slot in list(slots):
            end(slot, kill=True)

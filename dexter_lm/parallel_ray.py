"""The Ray backend of :func:`dexter_lm.parallel.run_tasks`: the same tasks on Ray actors.

Each worker is a Ray actor (one process holding one CPU) that runs the initializer once and
then one task at a time, so a worker keeps what it built (compiled scenes, synthesizers)
across tasks exactly as a local worker does. The driver hands out tasks, waits on their
results and watches the actors:

- an actor that dies (its process killed, the node lost, out of memory) fails its pending
  result with Ray's actor error; its task runs again on a fresh actor, ``retries`` times, then
  becomes :class:`~dexter_lm.parallel.TaskFailed` (``worker_lost``). Ray's own task and actor
  retries are off, so a task never runs twice behind the driver's back: a result is counted
  once, when the driver receives it, and a task whose actor died is counted only when it
  comes back from its new actor;
- a task past ``task_timeout`` has its actor killed (reason ``timeout``);
- an exception raised by the task function is raised in the driver as
  :class:`~dexter_lm.parallel.TaskError`, as with the local pool; so is a worker that cannot
  start (its initializer raised, or the task function does not import on that node), which a
  fresh worker would repeat.

Without an address a Ray instance is started on this machine (as many CPUs as workers, at
least the machine's cores; its workers see the driver's module path and run at its
priority, like the local pool's) and kept for the rest of the process, so a command that
runs many evaluations starts Ray once; with one (``auto`` on a cluster node,
``ray://head:10001`` from outside) the driver joins that cluster. Every node must have the
project installed and see the same paths for meshes and outputs (docs/scale.md).

This module imports ray at the top: it is imported only when the ray backend is asked for.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import ray
from ray.exceptions import RayActorError, WorkerCrashedError

from dexter_lm.parallel_outcomes import BackendError, TaskError, TaskFailed

logger = logging.getLogger("dexter_lm.parallel")  # the local pool's: warnings read the same


class _Worker:
    """One worker: the initializer once, then ``fn`` per task; replies carry the process id
    and whether ``fn`` returned or raised (a raise is the caller's error, not a lost worker)."""

    def __init__(self, fn: Callable[[Any], Any], initializer, initargs: tuple) -> None:
        self.fn = fn
        if initializer is not None:
            initializer(*initargs)

    def pid(self) -> int:
        return os.getpid()

    def run(self, task: Any) -> tuple[bool, Any]:
        try:
            return True, self.fn(task)
        except BaseException as err:  # noqa: BLE001 - sent to the driver, which raises it
            return False, f"{type(err).__name__}: {err}\n{traceback.format_exc()}"


_Actor = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_Worker)

# how long the driver waits for a worker to start while no task is running: past it, a run
# that cannot get a worker (no free CPU on the cluster, a node that never comes) is an error
# with the cluster's resources in it, never a silent wait; an autoscaling cluster adding nodes
# starts within it
START_TIMEOUT_S = 600.0
START_NOTICE_S = 30.0  # such a wait is reported once it is this long
# ``ray.kill`` goes through Ray's control store and waits for its answer, and on a busy machine
# that answer can fail to come (seen in one of a few test runs: the driver waited for good at
# the end of a run whose every task had returned). A kill is therefore asked for in a thread and
# waited on this long; past it the run goes on, with a warning (the actor, told to die, exits
# when Ray gets to it, or when this process's Ray session ends)
KILL_TIMEOUT_S = 10.0


def _kill(actor: Any) -> None:
    """Force an actor's end (its task, if any, is abandoned), waiting at most
    :data:`KILL_TIMEOUT_S` for Ray to confirm."""
    done = threading.Event()

    def run() -> None:
        try:
            ray.kill(actor, no_restart=True)
        except Exception:  # noqa: BLE001 - an actor already gone: nothing left to end
            pass
        finally:
            done.set()

    threading.Thread(target=run, name="dexter-ray-kill", daemon=True).start()
    if not done.wait(KILL_TIMEOUT_S):
        logger.warning("warning: Ray did not confirm a worker's kill within %g s; going on",
                       KILL_TIMEOUT_S)  # fmt: skip


def _retire(actor: Any) -> None:
    """End an idle actor the gentle way: it exits once it has nothing queued, and nothing here
    waits for that (no call to the control store, unlike :func:`_kill`)."""
    try:
        actor.__ray_terminate__.remote()
    except Exception:  # noqa: BLE001 - an actor already gone: nothing left to end
        pass


def connect(address: str | None, workers: int) -> None:
    """Join the cluster at ``address``, or start a Ray instance here; nothing if this process
    is connected already (a caller, or a test, may have started Ray itself)."""
    if ray.is_initialized():
        return
    try:
        if address is None:
            # the workers import what the driver imports, as the local pool's spawned
            # processes do (the driver's module search path, not only the installed packages),
            # and run at its priority, as local workers do (Ray's default niceness is 15)
            path = os.pathsep.join(p for p in sys.path if p)
            ray.init(
                num_cpus=max(workers, os.cpu_count() or 1),
                include_dashboard=False,
                configure_logging=False,
                runtime_env={"env_vars": {"PYTHONPATH": path}},
                _system_config={"worker_niceness": 0},
            )
        else:
            ray.init(address=address, configure_logging=False)
    except Exception as err:  # Ray raises plain Exceptions for a node that did not start
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        hint = (
            "is it running? (ray start --head on its head node)"
            if address
            else "on a busy machine, start one first (ray start --head) and pass --address auto"
        )
        raise BackendError(f"--backend ray: could not reach {where}: {err}; {hint}") from None
    cpus = ray.cluster_resources().get("CPU", 0)
    if cpus < workers:
        logger.warning(
            "warning: %d workers asked for, but the Ray cluster has %g CPUs; the rest wait "
            "until it has room (an autoscaling cluster grows to it)",
            workers,
            cpus,
        )


@dataclass
class _Slot:
    actor: Any
    pid_ref: Any  # the actor's first reply: it has started
    process: str | None = None  # its process id, once that reply is in
    task: tuple[int, Any, int] | None = None  # (index, task, attempts so far)
    ref: Any = None
    started: float = 0.0

    def pid(self) -> str:
        return self.process or "?"


def _init_error(err: Exception) -> TaskError | None:
    """The error to raise for an actor that never started (its initializer raised, or it could
    not load the task function): a fresh one would fail the same way."""
    if not getattr(err, "actor_init_failed", False):
        return None
    return TaskError(
        f"a Ray worker could not start (on a cluster, every node needs the project installed): "
        f"{err}"
    )


def run_tasks_ray(
    fn: Callable[[Any], Any],
    tasks: Iterable[Any],
    *,
    workers: int,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    task_timeout: float | None = None,
    retries: int = 1,
    address: str | None = None,
) -> Iterator[tuple[int, Any]]:
    """:func:`dexter_lm.parallel.run_tasks` on Ray (its arguments were checked there)."""
    queue: deque[tuple[int, Any, int]] = deque((i, t, 0) for i, t in enumerate(tasks))
    if not queue:
        return
    connect(address, workers)
    slots: list[_Slot] = []

    def start() -> _Slot:
        actor = _Actor.remote(fn, initializer, initargs)
        slot = _Slot(actor, actor.pid.remote())
        slots.append(slot)
        return slot

    def end(slot: _Slot) -> None:
        # a worker with a task in hand (timed out, or left by an error), or one never reported
        # started, must be stopped; an idle one is told to exit
        if slot.task is None and slot.process is not None:
            _retire(slot.actor)
        else:
            _kill(slot.actor)
        slots.remove(slot)

    def lost(slot: _Slot, reason: str, message: str) -> tuple[int, Any] | None:
        """The actor of ``slot`` is gone: requeue its task or return its failure."""
        assert slot.task is not None
        index, task, attempts = slot.task
        end(slot)
        if attempts < retries:
            logger.warning("warning: %s; running it again on a fresh worker", message)
            queue.appendleft((index, task, attempts + 1))
            return None
        logger.warning("warning: %s again; giving up on it", message)
        return index, TaskFailed(reason, message, attempts + 1)

    idle_since: float | None = None  # since when no task has run while workers start
    noticed = False  # whether that wait has been reported
    try:
        for _ in range(min(workers, len(queue))):
            start()
        while queue or any(s.task is not None for s in slots):
            if not slots:
                start()
            # a task goes only to an actor that has started and told its process id: the
            # task's time limit then counts its run, not a wait for room on the cluster, and
            # an actor killed in the task is named in the message
            waiting = [s for s in slots if s.process is None]
            if waiting:
                ready, _ = ray.wait([s.pid_ref for s in waiting], num_returns=len(waiting),
                                    timeout=0)  # fmt: skip
                for slot in (s for s in waiting if s.pid_ref in set(ready)):
                    try:
                        slot.process = str(ray.get(slot.pid_ref))
                    except (RayActorError, WorkerCrashedError) as err:
                        init = _init_error(err)
                        if init is not None:
                            raise init from None
                        slot.process = "?"  # died at once: its task will say so
            for slot in [s for s in slots if s.task is None and s.process is not None]:
                if not queue:
                    break
                slot.task = queue.popleft()
                slot.ref = slot.actor.run.remote(slot.task[1])
                slot.started = time.monotonic()
            busy = [s for s in slots if s.task is not None]
            timeout = None
            if task_timeout is not None and busy:
                now = time.monotonic()
                timeout = max(0.0, min(s.started + task_timeout - now for s in busy))
            refs = [s.ref for s in busy]
            waiting = [s.pid_ref for s in slots if s.process is None]
            if not busy and waiting:  # nothing runs: only a worker's start can end the wait
                if idle_since is None:
                    idle_since = time.monotonic()
                left = idle_since + START_TIMEOUT_S - time.monotonic()
                if left <= 0:
                    raise BackendError(
                        f"--backend ray: no Ray worker started within {START_TIMEOUT_S:g} s "
                        f"(the cluster has {ray.cluster_resources().get('CPU', 0):g} CPUs, "
                        f"{ray.available_resources().get('CPU', 0):g} free); is another job "
                        "holding them?"
                    )
                # a user waiting on workers that do not start is told so, once, with what the
                # cluster has (a wait for room is normal on a shared cluster, silence is not)
                waited = time.monotonic() - idle_since
                if waited >= START_NOTICE_S and not noticed:
                    noticed = True
                    logger.warning(
                        "warning: waiting for Ray workers to start (%.0f s so far; the cluster "
                        "has %g CPUs, %g free)", waited, ray.cluster_resources().get("CPU", 0),
                        ray.available_resources().get("CPU", 0),
                    )  # fmt: skip
                timeout = left if noticed else min(left, START_NOTICE_S - waited)
            else:
                idle_since = None
            ray.wait(refs + waiting, num_returns=1, timeout=timeout)
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0) if refs else ([], [])
            done = set(ready)
            for slot in busy:
                out = None
                if slot.ref in done:
                    try:
                        ok, value = ray.get(slot.ref)
                    except (RayActorError, WorkerCrashedError) as err:
                        init = _init_error(err)
                        if init is not None:
                            raise init from None
                        cause = str(err).strip().splitlines()[0] if str(err).strip() else ""
                        out = lost(
                            slot,
                            "worker_lost",
                            f"worker process {slot.pid()} (a Ray actor) died while running this "
                            f"task ({type(err).__name__}{': ' + cause if cause else ''})",
                        )
                    else:
                        index = slot.task[0]
                        slot.task, slot.ref = None, None
                        if not ok:
                            raise TaskError(f"task {index} failed in a worker: {value}")
                        yield index, value
                        continue
                elif task_timeout is not None and time.monotonic() - slot.started > task_timeout:
                    out = lost(
                        slot,
                        "timeout",
                        f"worker process {slot.pid()} (a Ray actor) gave no result within "
                        f"{task_timeout:g} s; it was killed",
                    )
                else:
                    continue
                if out is not None:
                    yield out
                # replace the worker while there is work it could take
                if queue and len(slots) < workers:
                    start()
    finally:
        for slot in list(slots):
            end(slot)

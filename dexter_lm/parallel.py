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

The same tasks can run on a Ray cluster instead (:class:`Backend` ``ray``, in
:mod:`dexter_lm.parallel_ray`): one Ray actor per worker, with the same guarantees (a dead
actor's task runs again on a fresh one, ``retries`` times, then :class:`TaskFailed`; a task past
``task_timeout`` has its actor killed; the task function's own exception is raised). A command
picks the backend with ``--backend`` or, for code that passes no backend, :func:`use_backend`.
"""

from __future__ import annotations

import contextlib
import importlib.util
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

from dexter_lm.parallel_outcomes import BackendError, TaskError, TaskFailed, WorkerLost

POLL_S = 1.0  # how often an idle worker checks that its parent is still alive
logger = logging.getLogger(__name__)  # unconfigured, its warnings go to stderr


BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Backend:
    """Where tasks run: ``local`` (worker processes on this machine) or ``ray`` (Ray actors:
    a Ray instance started here, or the cluster at ``address``, e.g. ``auto`` or
    ``ray://head:10001``)."""

    name: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.name not in BACKENDS:
            raise ValueError(f"backend: must be one of {', '.join(BACKENDS)}, got {self.name!r}")
        if self.address is not None and self.name != "ray":
            raise ValueError("address: only the ray backend connects to an address")

    @property
    def label(self) -> str:
        return self.name if self.address is None else f"{self.name} ({self.address})"

    def check(self) -> Backend:
        """``self``, once it is known to be usable here (ray installed): commands check this
        with their arguments, before any work."""
        if self.name == "ray" and importlib.util.find_spec("ray") is None:
            raise BackendError(
                "--backend ray: ray is not installed; install it with pip install "
                "'dexter-lm[ray]' (or pip install ray)"
            )
        return self


_DEFAULT = [Backend()]


def add_backend_arguments(parser) -> None:
    """``--backend`` and ``--address`` for a command whose workers may run on Ray."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where the workers run: local processes (default) or Ray actors, on a Ray "
        "instance started here or on the cluster at --address (needs pip install "
        "'dexter-lm[ray]'; docs/scale.md)",
    )
    parser.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: the Ray cluster to join ('auto' on one of its nodes, "
        "ray://HEAD:10001 from outside); default: start Ray on this machine",
    )


def backend_from_args(args) -> Backend:
    """The :class:`Backend` of parsed ``--backend``/``--address``, checked (ray installed)."""
    if args.address is not None and args.backend != "ray":
        raise ValueError("--address: only with --backend ray")
    return Backend(args.backend, args.address).check()


def default_backend() -> Backend:
    """The backend :func:`run_tasks` uses when given none (``local`` unless a caller chose
    another with :func:`use_backend`)."""
    return _DEFAULT[-1]


@contextlib.contextmanager
def use_backend(backend: Backend) -> Iterator[Backend]:
    """Run every :func:`run_tasks` inside the block that names no backend on ``backend``
    (how ``dexter results`` sends all its evaluations to Ray)."""
    _DEFAULT.append(backend)
    try:
        yield backend
    finally:
        _DEFAULT.pop()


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
    backend: Backend | None = None,
) -> Iterator[tuple[int, Any]]:
    """Run ``fn(task)`` for every task in ``workers`` processes (or Ray actors, see
    :class:`Backend`); yield ``(index, result)`` in completion order, where ``result`` is
    ``fn``'s return value or a :class:`TaskFailed`.

    ``fn`` and ``initializer`` must be importable module-level functions (they are sent to
    spawned workers). Closing the generator early ends the workers.
    """
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    if retries < 0:
        raise ValueError(f"retries: must be >= 0, got {retries}")
    if task_timeout is not None and not task_timeout > 0:
        raise ValueError(f"task_timeout: must be > 0, got {task_timeout}")
    backend = (backend or default_backend()).check()
    if backend.name == "ray":
        # ray is an optional dependency (the .[ray] extra): imported only when asked for
        from dexter_lm.parallel_ray import run_tasks_ray

        yield from run_tasks_ray(
            fn, tasks, workers=workers, initializer=initializer, initargs=initargs,
            task_timeout=task_timeout, retries=retries, address=backend.address,
        )  # fmt: skip
        return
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


_FORK_FN: Callable[[Any], Any] | None = None  # what forked workers call (inherited, not sent)


def _forked_start() -> None:
    # A forked child inherits the parent's OpenMP state but not its threads: a parallel region
    # with the parent's thread count waits for them forever (GNU OpenMP is not fork-safe). On
    # one thread torch runs every operation inline; the workers share the cores out anyway.
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
    # nor do Q1 scores need threads of their own here (dexter_lm.grasp.quality, where loaded)
    quality = sys.modules.get("dexter_lm.grasp.quality")
    if quality is not None:
        quality.Q1_THREADS = 1


def _call_forked(arg: Any) -> Any:
    if _FORK_FN is None:
        raise RuntimeError("forked worker: no function inherited (workers must be forked)")
    return _FORK_FN(arg)


def fork_map(fn: Callable[[Any], Any], args: Iterable[Any], workers: int, what: str) -> list:
    """``[fn(arg) for arg in args]``, computed in ``workers`` forked local processes.

    Forked workers inherit ``fn`` and everything it holds (a loaded model, a built hand
    model), so it may be a closure and starts in milliseconds; only the args and results are
    sent. Each worker runs torch and Q1 scores on one thread (the workers share the cores
    out, and a forked child cannot use the parent's OpenMP threads). Runs in this process
    where fork is not available, in a daemonic process (a pool's worker may not start
    processes) or with fewer than two workers or args. A worker lost for good raises
    :class:`WorkerLost` naming ``what``."""
    global _FORK_FN
    args = list(args)
    forkable = "fork" in mp.get_all_start_methods() and not mp.current_process().daemon
    if workers < 2 or len(args) < 2 or not forkable:
        return [fn(a) for a in args]
    out: dict[int, Any] = {}
    previous, _FORK_FN = _FORK_FN, fn
    try:
        # local processes always: forked workers inherit fn, a Ray actor would not
        for i, res in run_tasks(_call_forked, args, workers=min(workers, len(args)),
                                initializer=_forked_start, start_method="fork",
                                backend=Backend("local")):  # fmt: skip
            out[i] = raise_lost(res, what)
    finally:
        _FORK_FN = previous
    return [out[i] for i in range(len(args))]


def fork_map_bar(
    fn: Callable[[int], Any], n: int, workers: int, what: str, bar, per_worker: int
) -> list:
    """``[fn(i) for i in range(n)]`` by :func:`fork_map`, ``per_worker`` items per worker at a
    time, updating the tqdm ``bar`` after each batch, so that a long map shows its progress."""
    step = per_worker * max(1, workers)
    out: list = []
    for start in range(0, n, step):
        part = range(start, min(start + step, n))
        out += fork_map(fn, part, workers, what)
        bar.update(len(part))
    return out

"""One spawned worker process that runs jobs in turn, fed through a pipe (the lab's maps and sweeps).

Not ``ProcessPoolExecutor``: its queues hold named semaphores, and a queue collected by a
foreign thread's garbage collection while the interpreter exits is left half finalized, so
about one Ctrl-C in ten printed the resource tracker's "leaked semaphore" warning. A pipe
holds no semaphore, and the job order, cancellation and failure are plain to read here.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import Connection, wait
from typing import Any

_STOP = None  #: the feeder's end-of-jobs mark


class ProcessWorker(Executor):
    """One worker process (spawned on the first job) and the thread that feeds it, one job at a time.

    ``submit`` never blocks. A job's future completes in the feeder thread (its callbacks run
    there); a queued future that is cancelled is skipped. If the process dies, the job it ran
    and those queued fail with ``BrokenProcessPool`` and ``submit`` raises it from then on.

    Args:
        initializer: called with ``initargs`` in the process before its first job.
        name: the feeder thread's name.
    """

    def __init__(self, initializer: Callable[..., None], initargs: tuple = (), *, name: str = "fjmpc-worker") -> None:
        self._init = (initializer, initargs)
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._proc: Any = None
        self._conn: Connection | None = None  # the feeder's end of the pipe, once the process runs
        self._closed = False  # shut down, or broken
        self._why = "the worker is shut down"
        self._feeder = threading.Thread(target=self._feed, name=name, daemon=True)
        self._feeder.start()

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        """``fn(*args, **kwargs)`` in the process, after the jobs before it (all must pickle)."""
        with self._lock:
            if self._closed:
                raise BrokenProcessPool(self._why)
            fut: Future = Future()
            self._jobs.put((fut, fn, args, kwargs))
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """End the process now: a job it runs fails, queued jobs are cancelled (``cancel_futures``)
        or fail; ``wait`` for the process and the feeder to be gone."""
        with self._lock:
            self._closed = True
            if cancel_futures:
                self._cancel_queued()
            self._jobs.put(_STOP)
            proc = self._proc
        if proc is not None:
            proc.terminate()  # (the feeder, waiting on the job, sees the process end)
        if wait:
            self._feeder.join()

    def _cancel_queued(self) -> None:
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            if job is not _STOP:
                job[0].cancel()

    def _feed(self) -> None:
        try:
            while (job := self._jobs.get()) is not _STOP:
                alive = self._one(*job)
                job = None  # (nothing of a finished job, its result included, is kept while waiting)
                if not alive:
                    break
        finally:
            with self._lock:
                self._closed = True
                proc, self._proc = self._proc, None
            while not self._jobs.empty():  # (none can join: submit now refuses)
                job = self._jobs.get_nowait()
                if job is not _STOP and job[0].set_running_or_notify_cancel():
                    job[0].set_exception(BrokenProcessPool(self._why))
            if self._conn is not None:
                self._conn.close()
            if proc is not None:
                proc.terminate()
                proc.join()

    def _one(self, fut: Future, fn: Callable[..., Any], args: tuple, kwargs: dict) -> bool:
        """One job (skipped if cancelled); False if the process is gone or shut down."""
        if not fut.set_running_or_notify_cancel():
            return True
        if self._conn is None:
            self._conn = self._start()
        if self._conn is None:  # shut down before the process started
            fut.set_exception(BrokenProcessPool(self._why))
            return False
        return self._run(self._conn, fut, (fn, args, kwargs))

    def _start(self) -> Connection | None:
        ctx = multiprocessing.get_context("spawn")
        here, there = ctx.Pipe()
        with self._lock:
            if self._closed:
                return None
            self._proc = ctx.Process(target=_serve, args=(there, *self._init), daemon=True)
            self._proc.start()  # (under the lock: shutdown then sees the process, and ends it)
        there.close()
        return here

    def _run(self, conn: Connection, fut: Future, job: tuple) -> bool:
        """One job on the process; False if the process is gone (the job then failed)."""
        try:
            conn.send(job)
            ready = wait([conn, self._proc.sentinel])
            if conn not in ready:  # (a result sent just before the process ended is read first)
                raise EOFError
            ok, value = conn.recv()
        except (OSError, EOFError):
            with self._lock:
                if not self._closed:
                    self._why = "the worker process ended"
                self._closed = True
            fut.set_exception(BrokenProcessPool(self._why))
            return False
        except Exception as exc:  # the job does not pickle (nothing was sent): the caller's error
            fut.set_exception(exc)
            return True
        if ok:
            fut.set_result(value)
        else:
            fut.set_exception(value)
        return True


def _serve(conn: Connection, initializer: Callable[..., None], initargs: tuple) -> None:
    """The worker process: run each job received and send back (True, result) or (False, exception)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the terminal reaches the group: the server ends us
    initializer(*initargs)
    while True:
        try:
            fn, args, kwargs = conn.recv()
        except EOFError:  # the server closed its end
            return
        try:
            reply: tuple[bool, Any] = (True, fn(*args, **kwargs))
        except BaseException as exc:
            reply = (False, exc)
        try:
            conn.send(reply)
        except (OSError, EOFError):
            return
        except Exception as exc:  # a result or an exception that does not pickle
            conn.send((False, RuntimeError(f"{type(exc).__name__}: {exc}")))

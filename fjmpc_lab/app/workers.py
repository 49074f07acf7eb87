"""Per-session work queues on a few shared threads: one tab's burst never delays another's.

Every change a browser asks for (a slider value, a button, an upload, an analysis
refresh) becomes a job in that tab's ``Mailbox``. Jobs are keyed by what they change, and
a newer job with the same key replaces the queued one, so a slider drag (a burst of one
key) costs one application, its last value. A mailbox holds at most ``max_jobs`` keys and
is run by at most one worker at a time; after each batch it goes to the back of the
line. So with ``n`` workers a flooding tab holds at most one of them, and every other
tab's change waits at most one job of each flooding tab.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

log = logging.getLogger("fjmpc_lab.app")

Job = Callable[[], object]


class Workers:
    """``n`` daemon threads running the jobs of every ``Mailbox``, round robin.

    Attributes:
        jobs_run: jobs finished so far (all mailboxes).
    """

    def __init__(self, n: int = 3, name: str = "fjmpc-work") -> None:
        self._ready: queue.SimpleQueue[Mailbox | Callable[[], object] | None] = queue.SimpleQueue()
        self._threads = [threading.Thread(target=self._run, name=f"{name}-{i}", daemon=True) for i in range(n)]
        self.jobs_run = 0
        self._stopped = False
        for t in self._threads:
            t.start()

    def mailbox(self, max_jobs: int = 64) -> Mailbox:
        """A new, empty work queue for one session."""
        return Mailbox(self, max_jobs)

    def submit(self, job: Job) -> None:
        """Run one job that belongs to no mailbox (e.g. building a tab's lab)."""
        if not self._stopped:
            self._ready.put(job)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the threads after the jobs running now (queued ones are dropped)."""
        self._stopped = True
        for _ in self._threads:
            self._ready.put(None)
        for t in self._threads:
            t.join(timeout)

    def _run(self) -> None:
        while True:
            item = self._ready.get()
            if item is None or self._stopped:
                return
            if isinstance(item, Mailbox):
                item._drain()
            else:
                _run_job(item)
                self.jobs_run += 1
            item = None  # a parked worker must not keep its last job (and the tab behind it) alive


def _run_job(job: Job) -> None:
    try:
        job()
    except Exception:  # a job must never kill its worker; its owner reports to its client
        log.exception("session job failed")


class Mailbox:
    """One session's pending jobs, coalesced by key, bounded, run in order of first arrival.

    Attributes:
        refused: jobs refused since creation because the mailbox was full or closed.
    """

    def __init__(self, workers: Workers, max_jobs: int) -> None:
        self._workers = workers
        self._max = max_jobs
        self._lock = threading.Lock()
        self._pending: dict[str, Job] = {}
        self._scheduled = False
        self.closed = False
        self.refused = 0
        self._idle = threading.Condition(self._lock)

    def put(self, key: str, job: Job) -> bool:
        """Queue ``job`` under ``key`` (replacing a queued job of that key); False if refused."""
        with self._lock:
            if self.closed or (key not in self._pending and len(self._pending) >= self._max):
                self.refused += 1
                return False
            self._pending[key] = job
            if not self._scheduled:
                self._scheduled = True
                self._workers._ready.put(self)
            return True

    def close(self) -> None:
        """Drop the pending jobs and refuse new ones (the tab is gone)."""
        with self._lock:
            self.closed = True
            self._pending.clear()

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until nothing is queued or running (tests, benchmarks); False on timeout."""
        with self._idle:
            return self._idle.wait_for(lambda: not self._scheduled, timeout)

    def _drain(self) -> None:
        with self._lock:
            batch, self._pending = self._pending, {}
        for job in batch.values():
            if self.closed:
                break
            _run_job(job)
            self._workers.jobs_run += 1
        with self._lock:
            if self._pending and not self.closed:
                self._workers._ready.put(self)  # to the back of the line: others go first
            else:
                self._scheduled = False
                self._pending.clear()
                self._idle.notify_all()

"""Per-session work queues on a few shared threads: one tab's burst never delays another's.

Every change a browser asks for (a slider value, a button, an upload, an analysis
refresh) becomes a job in that tab's ``Mailbox``. Jobs are keyed by what they change, and
a newer job with the same key replaces the queued one, so a slider drag (a burst of one
key) costs one application, its last value. A mailbox holds at most ``max_jobs`` keys and
is run by at most one worker at a time; after each batch it goes to the back of the
line. So with ``n`` workers a flooding tab holds at most one of them, and every other
tab's change waits at most one job of each flooding tab.

A tab's jobs also take at most ``DUTY`` of the wall time: after a batch that took d
seconds, its next batch waits d·(1/DUTY − 1). A flood of values whose every job rebuilds
the controller (a K slider sent 500 times a second) otherwise kept one worker busy for
as long as it lasted, holding the GIL from the event loop that ticks every tab.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable

log = logging.getLogger("fjmpc_lab.app")

Job = Callable[[], object]
DUTY = 0.25  #: most of the wall time one tab's jobs may take, averaged over a batch and its rest
REST_MIN_S = 0.002  #: batches shorter than this rest not at all [s]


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
        self._resting: list[tuple[float, int, Mailbox]] = []  # (when it may run again, tie, mailbox)
        self._order = itertools.count()
        self._wake = threading.Condition()
        self._timer = threading.Thread(target=self._rest_timer, name=f"{name}-rest", daemon=True)
        for t in self._threads:
            t.start()
        self._timer.start()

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
        with self._wake:
            self._resting.clear()
            self._wake.notify()
        for t in (*self._threads, self._timer):
            t.join(timeout)

    def _rest(self, mailbox: Mailbox, seconds: float) -> None:
        """Put ``mailbox`` back in line after ``seconds`` [s]."""
        with self._wake:
            heapq.heappush(self._resting, (time.monotonic() + seconds, next(self._order), mailbox))
            self._wake.notify()

    def _rest_timer(self) -> None:
        with self._wake:
            while not self._stopped:
                now = time.monotonic()
                while self._resting and self._resting[0][0] <= now:
                    self._ready.put(heapq.heappop(self._resting)[2])
                self._wake.wait(None if not self._resting else self._resting[0][0] - now)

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
        t0 = time.monotonic()
        for job in batch.values():
            if self.closed:
                break
            _run_job(job)
            self._workers.jobs_run += 1
        took = time.monotonic() - t0
        with self._lock:
            if self._pending and not self.closed:
                if took >= REST_MIN_S:  # a costly batch: rest, so the tab takes at most DUTY of the time
                    self._workers._rest(self, took * (1.0 / DUTY - 1.0))
                else:
                    self._workers._ready.put(self)  # to the back of the line: others go first
            else:
                self._scheduled = False
                self._pending.clear()
                self._idle.notify_all()

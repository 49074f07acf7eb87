"""The lab's worker process (``app.infra.worker``): order, failure, cancellation, and what it leaves behind."""

from __future__ import annotations

import argparse
import gc
import operator
import os
import signal
import threading
import time
import weakref
from concurrent.futures import CancelledError
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import resource_tracker
from pathlib import Path

import pytest

from fjmpc_lab.app.infra.worker import ProcessWorker

DEADLINE = 120.0  #: [s] a spawned interpreter on a busy 2-core machine


def _worker() -> ProcessWorker:
    return ProcessWorker(os.getpid)  # (any picklable initializer)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "zombie" in f.read().lower()
    except OSError:
        return True


def test_jobs_run_in_turn_in_another_process_and_failures_come_back() -> None:
    w = _worker()
    try:
        pid = w.submit(os.getpid).result(DEADLINE)
        assert pid != os.getpid()
        futs = [w.submit(operator.add, i, 10) for i in range(5)]
        assert [f.result(DEADLINE) for f in futs] == [10, 11, 12, 13, 14]
        with pytest.raises(ZeroDivisionError):
            w.submit(operator.truediv, 1, 0).result(DEADLINE)
        with pytest.raises(TypeError):  # a job that does not pickle is the caller's error; the worker goes on
            w.submit(operator.add, threading.Lock(), 1).result(DEADLINE)
        assert w.submit(os.getpid).result(DEADLINE) == pid  # one process for all of them
    finally:
        w.shutdown()


def test_the_worker_keeps_nothing_of_a_finished_job() -> None:
    """A result (a rendered map, a sweep's picture) is the caller's alone once its future is dropped."""
    w = _worker()
    try:
        fut = w.submit(argparse.Namespace, picture=bytes(1 << 20))
        result = weakref.ref(fut.result(DEADLINE))
        del fut
        gc.collect()
        assert result() is None
    finally:
        w.shutdown()


def test_a_cancelled_job_never_runs(tmp_path: Path) -> None:
    w = _worker()
    try:
        w.submit(os.getpid).result(DEADLINE)
        busy = w.submit(time.sleep, 1.0)
        skipped = w.submit((tmp_path / "skipped").touch)
        after = w.submit((tmp_path / "after").touch)
        assert skipped.cancel()
        after.result(DEADLINE)
        assert busy.done() and (tmp_path / "after").exists() and not (tmp_path / "skipped").exists()
        with pytest.raises(CancelledError):
            skipped.result()
    finally:
        w.shutdown()


def test_a_killed_process_fails_its_job_and_the_queued_ones_and_refuses_more() -> None:
    w = _worker()
    try:
        pid = w.submit(os.getpid).result(DEADLINE)
        running, queued = w.submit(time.sleep, 60.0), w.submit(os.getpid)
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        for fut in (running, queued):
            with pytest.raises(BrokenProcessPool, match="ended"):
                fut.result(DEADLINE)
        with pytest.raises(RuntimeError):  # (what AnalysisMaps takes as: run in a thread from now on)
            w.submit(os.getpid)
    finally:
        w.shutdown()


def test_shutdown_ends_a_running_job_at_once_and_leaves_no_thread_process_or_semaphore(monkeypatch) -> None:
    named: list[str] = []
    register = resource_tracker.register
    monkeypatch.setattr(resource_tracker, "register", lambda name, rtype: (named.append(rtype), register(name, rtype)))
    threads = threading.active_count()
    w = _worker()
    pid = w.submit(os.getpid).result(DEADLINE)
    running, queued = w.submit(time.sleep, 600.0), w.submit(os.getpid)
    while not running.running():  # (taken by the feeder and sent)
        time.sleep(0.01)
    t0 = time.monotonic()
    w.shutdown(wait=True, cancel_futures=True)
    assert time.monotonic() - t0 < 30.0  # not the 600 s of the job
    assert queued.cancelled()
    with pytest.raises(BrokenProcessPool, match="shut down"):
        running.result(0)
    assert _gone(pid) and threading.active_count() == threads
    assert "semaphore" not in named  # nothing the resource tracker could report leaked at exit
    with pytest.raises(RuntimeError):
        w.submit(os.getpid)


def test_shutdown_before_the_first_job_starts_no_process() -> None:
    w = _worker()
    w.shutdown()
    with pytest.raises(RuntimeError):
        w.submit(os.getpid)
    assert not w._feeder.is_alive()

"""A sweep's chunks on Dask: the local cluster, a few chunks in flight, Ctrl-C and a frozen cluster.

* The terminal sends Ctrl-C to the whole process group: the local cluster's worker processes
  are started with SIGINT ignored (they inherit it), so only this process handles it and no
  worker prints a traceback; their logging is silenced likewise.
* Chunks are submitted a few at a time (``2 ×`` the workers' threads) from a lazy iterator:
  a sweep of a million runs holds a handful of futures, not a million. The spec goes to the
  cluster once, as a task of its own the chunks depend on: inside every chunk's task (90 kB
  for a 10,000-value axis) the scheduler's memory grew by 0.5 MB a chunk; as a task (not
  scattered data) it is recomputed if the workers holding it die.
* Ctrl-C sets a flag the loop reads every ``POLL`` seconds: the futures in flight are
  cancelled, the cluster closed, and ``interrupted()`` is raised; the parts on disk stay.
* No chunk finished and no worker alive for ``stall`` seconds: ``SweepError``, one line.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from fjmpc_lab.runs.sweep import Spec, SweepError, run_chunk

CONNECT_TIMEOUT = 5.0  #: to reach a scheduler [s]
CLOSE_TIMEOUT = 10.0  #: to close the client and the local cluster [s]
POLL = 0.05  #: how often the loop looks at its futures and the Ctrl-C flag [s]
ALIVE_EVERY = 1.0  #: how often it asks the scheduler for its workers [s]


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:200]}" if text else type(e).__name__


@contextlib.contextmanager
def quiet_dask() -> Iterator[None]:
    """Silence this process's distributed logging (scheduler, client, nannies' warnings) while the block runs."""
    log = logging.getLogger("distributed")
    before = log.level
    log.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        log.setLevel(before)


@contextlib.contextmanager
def _sigint(handler: Any) -> Iterator[None]:
    """SIGINT handled by ``handler`` (or ``signal.SIG_IGN``) in the block; nothing off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


def local_cluster(n: int) -> Any:
    """A ``LocalCluster`` of ``n`` one-thread worker processes that ignore SIGINT and log nothing.

    Raises:
        SweepError: the cluster cannot start here (one line naming the cause and what to do instead).
    """
    from distributed import LocalCluster

    try:
        with _sigint(signal.SIG_IGN):  # a disposition SIG_IGN survives the spawn: Python then keeps it
            return LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.CRITICAL
            )
    except Exception as e:  # noqa: BLE001 - whatever stops it (permissions, sockets, spawn), in one line
        what = f"{n} worker process{'es' if n != 1 else ''}"
        raise SweepError(
            f"cannot start a local Dask cluster of {what} ({_first_line(e)}); "
            "--workers 0 computes in this process, --scheduler uses a running cluster"
        ) from None


def run_on_dask(
    spec: Spec,
    todo: Iterator[list[int]],
    store: Callable[[list[int], dict[str, list[Any]]], None],
    scheduler: str | None,
    workers: int | None,
    *,
    stall: float,
    interrupted: Callable[[], BaseException],
) -> None:
    """Compute every chunk of ``todo`` on Dask and ``store`` each as it completes.

    Args:
        scheduler: ``tcp://HOST:PORT``, or None for a ``local_cluster`` of ``workers`` (default one per core).
        stall: no chunk finished and no live worker for this long [s]: ``SweepError``.
        interrupted: the exception to raise after Ctrl-C, once the cluster is closed.
    """
    import os

    from distributed import Client

    stop = threading.Event()
    complete = False
    with quiet_dask():
        cluster = local_cluster(workers or os.cpu_count() or 1) if scheduler is None else None
        client = None
        try:
            with _sigint(lambda *_: stop.set()):
                try:
                    client = Client(
                        cluster if cluster is not None else scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False
                    )
                except (OSError, TimeoutError) as e:
                    raise SweepError(
                        f"no Dask scheduler answers at {scheduler} within {CONNECT_TIMEOUT:g} s ({_first_line(e)})"
                    ) from None
                complete = _drive(client, spec, todo, store, stop, stall, scheduler or "the local cluster")
        finally:
            with _sigint(signal.SIG_IGN):  # a second Ctrl-C while closing: no traceback from half-closed Dask
                if client is not None:
                    with contextlib.suppress(Exception):
                        client.close(timeout=CLOSE_TIMEOUT)
                if cluster is not None:
                    with contextlib.suppress(Exception):
                        cluster.close(timeout=CLOSE_TIMEOUT)
    if not complete:  # Ctrl-C before the last chunk was stored
        raise interrupted()


def _workers(client: Any) -> int | None:
    """Threads of the live workers; None if the scheduler does not answer."""
    try:
        return int(sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001 - a lost scheduler: as good as no worker
        return None


def _result(client: Any, f: Any, ids: list[int], stop: threading.Event, stall: float, where: str) -> Any:
    """The result of the finished ``f``, or None after Ctrl-C. A finished chunk's data lives on
    its worker: killed after it finished, the data is gone and Dask recomputes it only on a live
    worker, so ``f.result()`` alone would wait forever. Wait while one lives; none for ``stall``
    seconds: ``SweepError``, as for a chunk that never finished."""
    last_alive = time.monotonic()
    while not stop.is_set():
        try:
            return f.result(timeout=min(stall, 1.0))
        except (TimeoutError, asyncio.TimeoutError):
            now = time.monotonic()
            if _workers(client):
                last_alive = now
            elif now - last_alive > stall:
                raise SweepError(f"no chunk finished and no Dask worker alive at {where} for {stall:g} s") from None
        except Exception as exc:  # noqa: BLE001 - e.g. the scheduler lost while fetching: one line
            raise SweepError(f"the chunk of runs {ids[0]}-{ids[-1]} failed on Dask ({_first_line(exc)})") from None
    return None


def _same(x: Any) -> Any:
    return x


def _drive(
    client: Any,
    spec: Spec,
    todo: Iterator[list[int]],
    store: Callable[[list[int], dict[str, list[Any]]], None],
    stop: threading.Event,
    stall: float,
    where: str,
) -> bool:
    """Keep a few chunks in flight until all are stored (True) or Ctrl-C set ``stop`` (False)."""
    pending: dict[Any, list[int]] = {}
    on_cluster = client.submit(_same, spec, pure=False)
    threads = _workers(client) or 1
    exhausted = False
    last_alive = last_asked = time.monotonic()
    try:
        while not stop.is_set():
            while not exhausted and len(pending) < max(4, 2 * threads):  # a few in flight, the rest not yet made
                ids = next(todo, None)
                if ids is None:
                    exhausted = True
                else:
                    pending[client.submit(run_chunk, on_cluster, ids, pure=False, retries=2)] = ids
            if not pending:
                return True
            # "lost": its data went with a killed worker; Dask recomputes it on a live one (else: the stall)
            finished = [f for f in pending if f.done() and f.status != "lost"]
            now = time.monotonic()
            if finished:
                last_alive = now
            elif now - last_asked >= ALIVE_EVERY:
                last_asked = now
                alive = _workers(client)
                if alive:
                    threads, last_alive = alive, now
                elif now - last_alive > stall:
                    raise SweepError(f"no chunk finished and no Dask worker alive at {where} for {stall:g} s")
            for f in finished:
                if f.status == "lost":  # its worker was killed since (by a chunk stored just now): recomputed
                    continue
                ids = pending.pop(f)
                if f.status != "finished":
                    exc = f.exception() if f.status == "error" else None
                    raise SweepError(
                        f"the chunk of runs {ids[0]}-{ids[-1]} failed on Dask "
                        f"({_first_line(exc) if exc is not None else f.status})"
                    )
                result = _result(client, f, ids, stop, stall, where)
                if result is None:  # Ctrl-C while fetching it
                    return False
                store(ids, result)
            if not finished:
                stop.wait(POLL)
        return False
    finally:
        with contextlib.suppress(Exception):
            client.cancel([*pending, on_cluster])


__all__ = ["local_cluster", "quiet_dask", "run_on_dask"]

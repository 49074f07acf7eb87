"""How long a burst of tabs and one tab's flood take: part of ``fjmpc-lab bench --class``.

The tests check that these happen (tabs freed, a bystander's change applied); the times,
which depend on the machine and its load, are measured here. Raw websocket clients in
this process, on a fresh server.
"""

from __future__ import annotations

import gc
import statistics
import threading
import time
import weakref
from typing import Any

from fjmpc_lab.devtools.bench import _rss_mb
from fjmpc_lab.devtools.rawclient import RawClient


def _until(cond: Any, timeout: float, step: float = 0.005) -> float | None:
    """Seconds until ``cond()`` is true, or None after ``timeout`` [s]."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return time.monotonic() - t0
        time.sleep(step)
    return None


def tabs_opened_and_closed(n: int = 200, quick_every: int = 4) -> dict[str, Any]:
    """``n`` tabs opened and closed one after another, every ``quick_every``-th closed within
    0.2 s of connecting (while its lab is built); the others once their lab is up.

    Returns the wall time of the whole burst, each waited-for tab's build (connect to lab
    registered: median and largest), the time from the last close until nothing is held,
    what is left (labs, threads, reachable labs) and the server's RSS [MB] before, at its
    peak and after it returned freed memory (two TRIM_S periods later).
    """
    from fjmpc_lab.app.server import TRIM_S, LabServer

    server = LabServer("127.0.0.1", 0)
    try:
        rc = RawClient(server.port)  # warm up: the lazy imports
        server.wait_for_labs(1, timeout=60.0)
        rc.close()
        _until(lambda: not server.labs and not server.building(), 60.0)
        gc.collect()
        threads0, rss0 = threading.active_count(), _rss_mb()
        builds: list[float] = []
        alive: list[weakref.ref] = []
        peak = rss0
        t0 = time.monotonic()
        for i in range(n):
            before = set(server.labs)
            t_open = time.monotonic()
            rc = RawClient(server.port)
            if i % quick_every == 0:
                time.sleep(0.2 * (i % 3) / 2)  # 0, 0.1 or 0.2 s
            else:
                took = _until(lambda before=before: set(server.labs) - before, 60.0)
                if took is not None:
                    builds.append(time.monotonic() - t_open)
                    (cid,) = set(server.labs) - before
                    alive.append(weakref.ref(server.labs[cid]))
            rc.close()
            peak = max(peak, _rss_mb())
        burst = time.monotonic() - t0
        freed = _until(lambda: not server.labs and not server.building(), 120.0)
        time.sleep(2 * TRIM_S + 2.0)  # the server returns freed memory every TRIM_S
        gc.collect()
        return {
            "tabs": n,
            "burst_s": round(burst, 2),
            "build_median_s": round(statistics.median(builds), 3) if builds else None,
            "build_max_s": round(max(builds), 3) if builds else None,
            "freed_s": None if freed is None else round(freed, 2),
            "labs_left": len(server.labs),
            "threads_left": threading.active_count() - threads0,
            "reachable": sum(r() is not None for r in alive),
            "rss_start_mb": round(rss0, 1),
            "rss_peak_mb": round(peak, 1),
            "rss_end_mb": round(_rss_mb(), 1),
        }
    finally:
        server.stop()


def flood_delay(values: int = 10_000, seconds: float = 1.0) -> dict[str, Any]:
    """One tab sends ``values`` K values in ``seconds`` [s]; another tab sends its K mid-flood.

    Returns how long the other tab's K took to apply [s], how long the flood took to send,
    and how long after the start of the flood its last value applied [s] (the server reads
    a flooding connection at a bounded share of its loop).
    """
    from fjmpc_lab.app.infra.viser_adapter import handle_id
    from fjmpc_lab.app.server import LabServer

    server = LabServer("127.0.0.1", 0)
    flood, other = RawClient(server.port), RawClient(server.port)
    try:
        a, b = server.wait_for_labs(2, timeout=60.0)[:2]  # a: the flooding tab (first)
        uuid_a, uuid_b = handle_id(a.panel.inputs["K"]), handle_id(b.panel.inputs["K"])
        sent: list[float] = []

        def send() -> None:
            t0 = time.monotonic()
            for i in range(values):
                flood.send_gui_value(uuid_a, 100.0 + i % 2000)
                if i % 100 == 0:
                    time.sleep(max(0.0, t0 + i * seconds / values - time.monotonic()))
            flood.send_gui_value(uuid_a, 777.0)
            sent.append(time.monotonic() - t0)

        t_flood = time.monotonic()
        th = threading.Thread(target=send, daemon=True)
        th.start()
        time.sleep(0.3 * seconds)  # mid-flood
        other.send_gui_value(uuid_b, 1234.0)
        bystander = _until(lambda: b.session.joint.K == 1234.0, 60.0)
        th.join(120.0)
        last = _until(lambda: a.session.joint.K == 777.0, 600.0)
        return {
            "values": values,
            "bystander_s": None if bystander is None else round(bystander, 3),
            "sent_s": round(sent[0], 2) if sent else None,
            "last_applied_s": None if last is None else round(time.monotonic() - t_flood, 2),
        }
    finally:
        flood.close()
        other.close()
        server.stop()


def _s(seconds: float | None, limit: float) -> str:
    return f"not within {limit:g} s" if seconds is None else f"{seconds:g} s"


def format_tabs(tabs: dict[str, Any], flood: dict[str, Any]) -> str:
    """The lines ``fjmpc-lab bench --class`` prints after the class."""
    return (
        f"\n{tabs['tabs']} tabs opened and closed one after another (every 4th within 0.2 s): "
        f"{tabs['burst_s']:g} s; a tab's lab built in {tabs['build_median_s']} s (median), "
        f"{tabs['build_max_s']} s at most; all freed {_s(tabs['freed_s'], 120)} after the last close; left: "
        f"{tabs['labs_left']} labs, {tabs['threads_left']} threads, {tabs['reachable']} reachable labs; "
        f"RSS {tabs['rss_start_mb']:.0f} -> peak {tabs['rss_peak_mb']:.0f} -> {tabs['rss_end_mb']:.0f} MB"
        f"\nA flood of {flood['values']:,} K values from one tab (sent in {flood['sent_s']} s): "
        f"another tab's K, sent mid-flood, applied in {_s(flood['bystander_s'], 60)}; the flood's last "
        f"value {_s(flood['last_applied_s'], 600)} after its start"
    )

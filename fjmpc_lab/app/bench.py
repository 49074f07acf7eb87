"""Benchmark of the live lab: real-time factor per session with n sessions in one server.

Each session is a full lab (GUI, scene, plots, eigen view, Analysis tab) created by a raw
websocket client in a separate process that receives, but does not render, everything a
browser would (``fjmpc_lab.devtools.rawclient``). All sessions run MPC-fast with N_P = 50,
N_C = 5 at 1 kHz, pacing at 1×; plots stream at 24 Hz and the scene at 36 Hz as in the lab.

Real-time factor of a session = simulated time advanced / wall time, over the measured
window (1.0 = holds real time; the pacing never runs ahead, so it cannot exceed 1).
"""

from __future__ import annotations

import math
import os
import resource
import subprocess
import sys
import time
from typing import Any

import numpy as np

from fjmpc_lab.controllers import MPCFast


def bench_sessions(n_sessions: int, seconds: float, *, warmup: float = 3.0, browser: bool = False) -> dict[str, Any]:
    """Run ``n_sessions`` live sessions for ``seconds`` [s] and measure them.

    With ``browser=True`` the first session is a page in headless Chromium (rendering the
    scene and plots, in software WebGL) and the others are raw clients.

    Returns:
        ``rtf`` (list, per session), ``rtf_min``, ``rtf_mean``, ``plot_hz_min`` and
        ``scene_hz_min`` (UI updates per wall second of the slowest session),
        ``dropped_s_max`` (most wall time a session could not catch up on, in the window),
        ``rtf_held_min`` (1 − backlog dropped / wall time, worst session: 1.0 = never fell
        more than ``MAX_LAG`` behind; ``rtf`` above 1 is catch-up after a stall),
        ``lag_end_max_s`` (how far behind real time the worst session ended),
        ``machine_us_per_step`` (one bare MPC-fast step here, to compare machines),
        ``loop_busy`` (fraction of wall time the scheduler thread worked), ``overruns``
        (ticks that took longer than their period), ``cpu_s`` (server process CPU time in
        the window), ``safety_stops`` and ``deadline_misses`` (QP solves > Ts).
    """
    from fjmpc_lab.app.server import LabServer

    step_us = _calibrate()
    if n_sessions < 1 or not 0 < seconds <= 3600:
        raise ValueError("n_sessions >= 1 and 0 < seconds <= 3600")
    lab = LabServer("127.0.0.1", 0)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    n_raw = n_sessions - (1 if browser else 0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "fjmpc_lab.devtools.rawclient", str(lab.port), str(n_raw), str(seconds + warmup + 60)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    pw = chrome = None
    try:
        if browser:
            from playwright.sync_api import sync_playwright

            from fjmpc_lab.devtools.screenshot import CHROMIUM_ARGS

            pw = sync_playwright().start()
            chrome = pw.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            chrome.new_page(viewport={"width": 1600, "height": 1000}).goto(f"http://127.0.0.1:{lab.port}")
        labs = lab.wait_for_labs(n_sessions, timeout=30.0 + 2.0 * n_sessions)
        for lb in labs:
            s = lb.session
            s.set_value("controller", MPCFast.name)
            s.set_value("N_P", 50)
            s.set_value("N_C", 5)
            s.reset()
        time.sleep(warmup)
        sched = lab.scheduler

        def snap() -> tuple:
            return (time.perf_counter(), [lb.session.t for lb in labs], [lb.plots.pushes for lb in labs],
                    [lb.scene_pushes for lb in labs], sched.busy_s, sched.overruns,
                    resource.getrusage(resource.RUSAGE_SELF), dict(sched.cpu_s),
                    [lb.session.dropped_s for lb in labs])  # fmt: skip

        a = snap()
        time.sleep(seconds)
        b = snap()
        wall = b[0] - a[0]
        rtf = [(t1 - t0) / wall for t0, t1 in zip(a[1], b[1], strict=True)]
        dropped = [d1 - d0 for d0, d1 in zip(a[8], b[8], strict=True)]
        lag_end = [lb.session.lag_s() for lb in labs]
        plot_hz = [(p1 - p0) / wall for p0, p1 in zip(a[2], b[2], strict=True)]
        scene_hz = [(p1 - p0) / wall for p0, p1 in zip(a[3], b[3], strict=True)]
        cpu = (b[6].ru_utime + b[6].ru_stime) - (a[6].ru_utime + a[6].ru_stime)
        return {
            "n_sessions": n_sessions,
            "seconds": round(wall, 3),
            "rtf": [round(r, 4) for r in rtf],
            "rtf_min": round(min(rtf), 4),
            "rtf_mean": round(float(np.mean(rtf)), 4),
            "plot_hz_min": round(min(plot_hz), 1),
            "scene_hz_min": round(min(scene_hz), 1),
            "loop_busy": round((b[4] - a[4]) / wall, 3),
            "overruns": b[5] - a[5],
            "cpu_s": round(cpu, 2),
            "loop_cpu_sim_s": round(b[7]["sim"] - a[7]["sim"], 2),
            "loop_cpu_ui_s": round(b[7]["ui"] - a[7]["ui"], 2),
            "safety_stops": sum(lb.session.stop_event is not None for lb in labs),
            "deadline_misses": sum(lb.session.deadline_misses for lb in labs),
            "dropped_s_max": round(max(dropped), 3),
            "rtf_held_min": round(1.0 - max(dropped) / wall, 4),
            "lag_end_max_s": round(max(lag_end), 3),
            "machine_us_per_step": step_us,
        }
    finally:
        if chrome is not None:
            chrome.close()
        if pw is not None:
            pw.stop()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        lab.stop()


def _rss_mb(pid: int | None = None) -> float:
    with open(f"/proc/{pid or 'self'}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def bench_class(steady: int = 10, churn: int = 50, seconds: float = 300.0, *, sample_s: float = 5.0) -> dict[str, Any]:
    """A class: ``churn`` tabs opened and closed in a loop for ``seconds`` while ``steady`` stay open.

    The steady tabs run MPC-fast at 1× (raw clients in one process, the churning ones in
    another). Returns the steady tabs' real-time factor (worst over the samples), their
    worst step (the loop's largest single-step time, as the QP solve-time column records
    it), the server's RSS at start, end and peak [MB], and the tabs opened.
    """
    from fjmpc_lab.app.server import LabServer
    from fjmpc_lab.app.session import COL

    lab = LabServer("127.0.0.1", 0)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    run = [sys.executable, "-m", "fjmpc_lab.devtools.rawclient"]
    steady_proc = subprocess.Popen([*run, str(lab.port), str(steady), str(seconds + 120)], env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    churn_proc = None
    try:
        labs = lab.wait_for_labs(steady, timeout=60.0 + 2.0 * steady)
        time.sleep(3.0)
        rss0 = _rss_mb()
        churn_proc = subprocess.Popen([*run, "churn", str(lab.port), str(churn), str(seconds)], env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
        rss_peak, rtf_min, worst_step = rss0, math.inf, 0.0
        rss_minutes: list[float] = []
        t_end = time.perf_counter() + seconds
        last = (time.perf_counter(), [lb.session.t for lb in labs])
        while time.perf_counter() < t_end:
            time.sleep(sample_s)
            now = (time.perf_counter(), [lb.session.t for lb in labs])
            wall = now[0] - last[0]
            rtf_min = min(rtf_min, *((b - a) / wall for a, b in zip(last[1], now[1], strict=True)))
            last = now
            rss = _rss_mb()
            rss_peak = max(rss_peak, rss)
            if now[0] - t_end + seconds >= 60.0 * (len(rss_minutes) + 1):
                rss_minutes.append(round(rss, 1))
            for lb in labs:
                with lb.session.lock:
                    hist = lb.session.history.last()
                if len(hist):
                    worst_step = max(worst_step, float(np.max(hist[:, COL["qp_solve_s"]])))
        opened = int((churn_proc.communicate(timeout=120)[0] or "0").split()[-1])
        time.sleep(22.0)  # the server returns freed memory every 10 s: two periods
        return {
            "steady": steady, "churn": churn, "seconds": seconds, "tabs_opened": opened,
            "rtf_min": round(rtf_min, 4), "worst_step_ms": round(worst_step * 1e3, 2),
            "deadline_misses": sum(lb.session.deadline_misses for lb in labs),
            "rss_start_mb": round(rss0, 1),
            "rss_each_minute_mb": rss_minutes, "rss_end_mb": round(_rss_mb(), 1), "rss_peak_mb": round(rss_peak, 1),
            "labs_left": len(lab.labs) - steady,
        }  # fmt: skip
    finally:
        for proc in (churn_proc, steady_proc):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)
        lab.stop()


def _calibrate(steps: int = 3000) -> float:
    """Wall time of one MPC-fast step (N_P = 50, N_C = 5) of a bare Runner here [µs]."""
    from fjmpc_lab.controllers import make_controller
    from fjmpc_lab.params import PRESETS, JointParams
    from fjmpc_lab.references import make_reference
    from fjmpc_lab.simulate import Runner

    runner = Runner(make_controller(MPCFast.name, JointParams(), PRESETS[MPCFast.name]), make_reference("septic"))
    t0 = time.perf_counter()
    for _ in range(steps // 20):
        runner.advance(20)
    return round((time.perf_counter() - t0) / steps * 1e6, 2)


if __name__ == "__main__":
    import json

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    secs = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
    print(json.dumps(bench_sessions(n, secs, browser="--browser" in sys.argv)))

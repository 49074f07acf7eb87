"""Benchmarks behind ``fjmpc-lab bench``: the engine, the CLI and the live lab, on this machine.

Timings live here, not in the tests. Each figure is measured, printed and returned.

- the engine: loop speed of every controller, QP solve times of every backend, the Fig. 5
  map, the ``fjmpc-lab run`` command;
- the lab (``bench_sessions``): n sessions in one server, each a full lab created by a raw
  websocket client in a separate process (``fjmpc_lab.devtools.rawclient``) that receives,
  but does not render, what a browser would; MPC-fast at 1 kHz at 1×, plots at 24 Hz,
  scene at 36 Hz. A session's real-time factor = simulated time / wall time over the
  window (1.0 holds real time; the pacing never runs ahead);
- a class (``bench_class``): tabs that stay open while others are opened and closed.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from fjmpc_lab.engine.controllers import CONTROLLERS, PRESETS, controller_names
from fjmpc_lab.engine.controllers.mpc import CondensedMPC
from fjmpc_lab.engine.controllers.mpc_fast import MPCFast
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.references import make_reference
from fjmpc_lab.engine.solvers import DEFAULT_SOLVER, available_solvers, make_backend
from fjmpc_lab.runs.simulate import simulate


def loop_speed(controller: str = MPCFast.name, reference: str = "chirp", repeats: int = 3) -> dict[str, Any]:
    """Real-time factor of a whole run (simulated time / wall time), best and median of repeats."""
    ref = make_reference(reference)
    walls, sim_t = [], 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = simulate(controller, ref)
        walls.append(time.perf_counter() - t0)
        sim_t = len(tr) * tr.joint.Ts
    return {
        "controller": controller,
        "reference": reference,
        "sim_s": sim_t,
        "wall_best_s": min(walls),
        "rtf_best": sim_t / min(walls),
        "rtf_median": sim_t / statistics.median(walls),
        "us_per_step": min(walls) / (sim_t / tr.joint.Ts) * 1e6,
    }


def realism_cost(controller: str = MPCFast.name, reference: str = "chirp") -> list[dict[str, Any]]:
    """µs per step of one run under each part of the hardware preset, and under all of it.

    The parts: a stiffness error alone (the linear plant, exact ZOH, the flat loop), the
    friction alone (the nonlinear plant's RK4), the sensors and delay alone (the loop with
    the measurement chain), and the whole "hardware" preset.
    """
    from fjmpc_lab.engine.realism import REALISM, make_realism

    hw = REALISM["hardware"]
    parts = {
        "ideal": {},
        "plant.K error (linear plant)": {"plant.K": hw["plant.K"]},
        "friction (RK4 plant)": {k: hw[k] for k in ("plant.coulomb", "plant.d_theta")},
        "sensors + delay": {k: v for k, v in hw.items() if k.startswith("sensor.") or k == "seed"},
        "hardware preset": hw,
    }
    ref = make_reference(reference)
    rows = []
    for label, sets in parts.items():
        best = math.inf
        for _ in range(2):
            t0 = time.perf_counter()
            tr = simulate(controller, ref, realism=make_realism("ideal", sets))
            best = min(best, time.perf_counter() - t0)
        rows.append({"realism": label, "us_per_step": best / len(tr) * 1e6, "steps": len(tr)})
    return rows


def cli_run_speed(controller: str = MPCFast.name, reference: str = "chirp", repeats: int = 3) -> dict[str, Any]:
    """Wall time of the whole ``fjmpc-lab run --controller C --reference R --out FILE.csv``.

    ``cli.main`` is called in this process (interpreter start-up and imports excluded):
    parsing, building the controller, the run, its metrics and the CSV file. Best and first
    of ``repeats`` calls; the printed report goes nowhere.
    """
    from fjmpc_lab.cli import main

    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.csv"
        argv = ["run", "--controller", controller, "--reference", reference, "--out", str(out)]
        for _ in range(repeats):
            with contextlib.redirect_stdout(io.StringIO()):
                t0 = time.perf_counter()
                status = main(argv)
                walls.append(time.perf_counter() - t0)
            if status != 0:
                raise RuntimeError(f"fjmpc-lab {' '.join(argv)} exited with status {status}")
        size = out.stat().st_size
    sim_t = make_reference(reference).duration
    return {
        "controller": controller,
        "reference": reference,
        "sim_s": sim_t,
        "wall_best_s": min(walls),
        "wall_first_s": walls[0],
        "rtf_best": sim_t / min(walls),
        "rtf_first": sim_t / walls[0],
        "csv_bytes": size,
    }


class _Recorder:
    """Wraps an MPC's ``solve_state`` to keep every QP the loop poses: (z, lo, hi)."""

    def __init__(self, mpc: CondensedMPC) -> None:
        self.mpc = mpc
        self.calls: list[tuple[tuple[float, ...], float, float]] = []
        self._inner = mpc.solve_state

    def __call__(self, z: Any, lo: float, hi: float) -> tuple[float, float, int]:
        self.calls.append((tuple(z), lo, hi))
        return self._inner(z, lo, hi)


def qp_times(max_qps: int = 4000) -> dict[str, Any]:
    """Solve times of the MPC-fast preset's QP (N_P = 50, N_C = 5) for every backend.

    The QPs are the ones a 20 s chirp run poses (every step's state and bounds). The
    default path is timed inside the loop as it runs; every backend, DAQP's workspace
    alone included, then solves the same QPs (at most ``max_qps``, evenly spread, with
    every QP whose bounds are active kept), and its answer is compared with DAQP's.
    """
    ctrl = MPCFast(JointParams(), PRESETS[MPCFast.name])
    rec = _Recorder(ctrl.mpc)
    ctrl.mpc.solve_state = rec  # type: ignore[method-assign]
    tr = simulate(ctrl, "chirp")
    mpc = ctrl.mpc
    loop_solve = tr.qp_solve_s
    qps = []
    for z, lo, hi in rec.calls:
        f = mpc.Fz @ np.asarray(z)
        U = -(mpc.H_inv @ f)
        qps.append((f, np.full(mpc.N_C, lo), np.full(mpc.N_C, hi), bool(np.any(U < lo) or np.any(U > hi))))
    active = [q for q in qps if q[3]]
    free = [q for q in qps if not q[3]]
    keep = max(0, max_qps - len(active))
    sample = active + free[:: max(1, len(free) // max(1, keep))][:keep]
    results: dict[str, Any] = {
        "qps_in_run": len(qps),
        "qps_with_active_bounds": len(active),
        "default_in_loop": {
            "median_us": float(np.median(loop_solve)) * 1e6,
            "p99_us": float(np.percentile(loop_solve, 99)) * 1e6,
            "max_us": float(np.max(loop_solve)) * 1e6,
        },
        "backends": {},
    }
    # the backends alone, without the loop's unconstrained check; DAQP's answers are the reference
    daqp = make_backend(DEFAULT_SOLVER, mpc.H)
    exact = [daqp.solve(f, lb, ub).x for f, lb, ub, _ in sample]
    names = ["daqp (workspace alone)"] + [n for n in available_solvers() if n != DEFAULT_SOLVER]
    for name in names:
        backend = make_backend(DEFAULT_SOLVER if name.startswith("daqp ") else name, mpc.H)
        times, err, fails = [], 0.0, 0
        for (f, lb, ub, _), x_ref in zip(sample, exact, strict=True):
            x, dt = backend.solve(f, lb, ub)
            times.append(dt)
            if x is None:
                fails += 1
            else:
                err = max(err, float(np.max(np.abs(np.asarray(x) - x_ref))))
        results["backends"][name] = {
            "median_us": float(np.median(times)) * 1e6,
            "p99_us": float(np.percentile(times, 99)) * 1e6,
            "max_err_Nm": err,
            "failures": fails,
        }
    return results


def fig5_map() -> dict[str, Any]:
    """Wall time of the Fig. 5 SP validity map: 40 × 40 (K, γ_rf) × 3 ω_n, 5 s each at 1 kHz."""
    from fjmpc_lab.analysis.validity import GAMMA_GRID, K_GRID, OMEGA_GRID, validity_map

    t0 = time.perf_counter()
    validity_map()
    wall = time.perf_counter() - t0
    points = len(K_GRID) * len(GAMMA_GRID) * len(OMEGA_GRID)
    return {"points": points, "wall_s": wall, "steps_per_s": points * 5000 / wall}


def all_controllers(reference: str = "chirp") -> list[dict[str, Any]]:
    """``loop_speed`` of every controller's preset on ``reference`` (one run each)."""
    return [loop_speed(name, reference, repeats=1) for name in CONTROLLERS]


def lockstep_cost(reference: str = "chirp", chunk: int = 17, repeats: int = 2) -> dict[str, Any]:
    """Every controller in one ``Lockstep`` against each run alone (``simulate``), best of repeats.

    The lockstep advances ``chunk`` steps per call (a lab tick at 1×); costs are per run-step
    (a stopped run takes no steps) [µs], and per clock step of all the runs together [µs].
    """
    from fjmpc_lab.engine.controllers import make_controller
    from fjmpc_lab.runs.lockstep import MAX_RUNS, Lockstep
    from fjmpc_lab.runs.simulate import Runner

    names = tuple(CONTROLLERS)[:MAX_RUNS]
    ref = make_reference(reference)
    n = round(ref.duration / JointParams().Ts)
    sizes = [chunk] * (n // chunk) + [n % chunk]
    lock_walls, alone_walls, whole_walls = [], [], []
    for _ in range(repeats):
        ls = Lockstep(names, reference=ref, keep=False)
        t0 = time.perf_counter()
        for size in sizes:
            ls.advance(size)
        lock_walls.append(time.perf_counter() - t0)
        wall, steps = 0.0, 0
        for name in names:  # one run alone at a time, in the same chunks
            runner = Runner(make_controller(name), ref)
            t0 = time.perf_counter()
            steps += sum(len(runner.advance(size).t) for size in sizes)
            wall += time.perf_counter() - t0
        alone_walls.append(wall)
        t0 = time.perf_counter()
        for name in names:
            simulate(name, ref)
        whole_walls.append(time.perf_counter() - t0)
    run_steps = sum(m["steps"] for m in ls.metrics().values())
    assert run_steps == steps
    return {
        "controllers": names,
        "steps": n,
        "run_steps": run_steps,
        "chunk": chunk,
        "lockstep_us_per_clock_step": min(lock_walls) / n * 1e6,
        "lockstep_us_per_run_step": min(lock_walls) / run_steps * 1e6,
        "alone_us_per_run_step": min(alone_walls) / run_steps * 1e6,
        "simulate_us_per_run_step": min(whole_walls) / run_steps * 1e6,
    }


def format_report(
    loop: dict[str, Any], qp: dict[str, Any], others: list[dict[str, Any]], cli: dict[str, Any] | None = None
) -> str:
    """The bench's printed report (``cli``: the figures of ``cli_run_speed``, if measured)."""
    j = JointParams()
    g = PRESETS[MPCFast.name]
    lines = [
        f"Loop: {loop['controller']} on a {loop['sim_s']:.0f} s {loop['reference']} at {1 / j.Ts:.0f} Hz "
        f"(N_P={g.N_P}, N_C={g.N_C}): {loop['wall_best_s']:.3f} s wall, "
        f"{loop['rtf_best']:.0f}x real time (median of runs {loop['rtf_median']:.0f}x), "
        f"{loop['us_per_step']:.1f} µs per step",
    ]
    if cli is not None:
        lines.append(
            f"CLI run: fjmpc-lab run --controller {cli['controller']} --reference {cli['reference']} --out FILE.csv "
            f"({cli['csv_bytes'] / 1e6:.1f} MB), in-process: {cli['wall_best_s']:.3f} s wall, "
            f"{cli['rtf_best']:.0f}x real time (first call {cli['rtf_first']:.0f}x)"
        )
    lines += [
        "",
        "Every controller, one run of the chirp:",
    ]
    lines += [
        f"  {o['controller']:<9} {o['rtf_best']:7.0f}x real time  {o['us_per_step']:6.1f} µs/step" for o in others
    ]
    d = qp["default_in_loop"]
    lines += [
        "",
        f"QP of the MPC-fast preset, {qp['qps_in_run']} QPs posed by the chirp run "
        f"({qp['qps_with_active_bounds']} with active bounds):",
        f"  default solver '{DEFAULT_SOLVER}' in the loop: median {d['median_us']:.1f} µs, p99 {d['p99_us']:.1f} µs, "
        f"max {d['max_us']:.1f} µs",
        f"  {'backend':<22} {'median µs':>10} {'p99 µs':>9} {'max |ΔU| N·m':>13} {'failures':>8}",
    ]
    for name, b in qp["backends"].items():
        lines.append(
            f"  {name:<22} {b['median_us']:>10.1f} {b['p99_us']:>9.1f} {b['max_err_Nm']:>13.2e} {b['failures']:>8d}"
        )
    return "\n".join(lines)


def bench_sessions(
    n_sessions: int, seconds: float, *, warmup: float = 3.0, browser: bool = False, compare: bool = False
) -> dict[str, Any]:
    """Run ``n_sessions`` live sessions for ``seconds`` [s] and measure them.

    With ``browser=True`` the first session is a page in headless Chromium (rendering the
    scene and plots, in software WebGL) and the others are raw clients. With ``compare``
    each session compares all registered controllers (at most five) in lockstep.

    Returns:
        ``rtf`` (list, per session), ``rtf_min``, ``rtf_mean``, ``plot_hz_min`` and
        ``scene_hz_min`` (UI updates per wall second of the slowest session; ``_mean``: of
        all), ``ticks_hz`` (scheduler ticks per second; ``TICK_S`` asks for 60),
        ``dropped_s_max`` (most wall time a session could not catch up on, in the window),
        ``rtf_held_min`` (1 − backlog dropped / wall time, worst session: 1.0 = never fell
        more than ``MAX_LAG`` behind; ``rtf`` above 1 is catch-up after a stall),
        ``lag_end_max_s`` (how far behind real time the worst session ended),
        ``machine_us_per_step`` (one bare MPC-fast step here, to compare machines),
        ``loop_busy`` (fraction of wall time the scheduler's ticks took), ``overruns``
        (ticks that took longer than their period), ``cpu_s`` (server process CPU time in
        the window), ``loop_cpu_sim_s`` and ``loop_cpu_ui_s`` (the ticks' wall time
        stepping and building frames), ``batched`` (the fraction of session steps taken in
        batches), ``safety_stops`` and ``deadline_misses`` (QP solves > Ts).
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
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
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
            if compare:
                s.set_compare(tuple(n for n in controller_names() if n != MPCFast.name)[:4])
        time.sleep(warmup)
        sched = lab.scheduler

        def snap() -> tuple:
            return (
                time.perf_counter(),
                [lb.session.t for lb in labs],
                [lb.plots.pushes for lb in labs],
                [lb.scene_pushes for lb in labs],
                sched.busy_s,
                sched.overruns,
                resource.getrusage(resource.RUSAGE_SELF),
                dict(sched.cpu_s),
                [lb.session.dropped_s for lb in labs],
                sched.batched_steps,
                sched.ticks,
            )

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
            "plot_hz_mean": round(float(np.mean(plot_hz)), 1),
            "scene_hz_mean": round(float(np.mean(scene_hz)), 1),
            "ticks_hz": round((b[10] - a[10]) / wall, 1),
            "loop_busy": round((b[4] - a[4]) / wall, 3),
            "overruns": b[5] - a[5],
            "cpu_s": round(cpu, 2),
            "loop_cpu_sim_s": round(b[7]["sim"] - a[7]["sim"], 2),
            "loop_cpu_ui_s": round(b[7]["ui"] - a[7]["ui"], 2),
            "batched": round((b[9] - a[9]) / max(sum(b[1]) - sum(a[1]), 1e-9) * labs[0].session.joint.Ts, 3),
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
    from fjmpc_lab.session.lab_session import COL

    lab = LabServer("127.0.0.1", 0)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    run = [sys.executable, "-m", "fjmpc_lab.devtools.rawclient"]
    steady_proc = subprocess.Popen(
        [*run, str(lab.port), str(steady), str(seconds + 120)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    churn_proc = None
    try:
        labs = lab.wait_for_labs(steady, timeout=60.0 + 2.0 * steady)
        time.sleep(3.0)
        rss0 = _rss_mb()
        churn_proc = subprocess.Popen(
            [*run, "churn", str(lab.port), str(churn), str(seconds)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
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
            "steady": steady,
            "churn": churn,
            "seconds": seconds,
            "tabs_opened": opened,
            "rtf_min": round(rtf_min, 4),
            "worst_step_ms": round(worst_step * 1e3, 2),
            "deadline_misses": sum(lb.session.deadline_misses for lb in labs),
            "rss_start_mb": round(rss0, 1),
            "rss_each_minute_mb": rss_minutes,
            "rss_end_mb": round(_rss_mb(), 1),
            "rss_peak_mb": round(rss_peak, 1),
            "labs_left": len(lab.labs) - steady,
        }
    finally:
        for proc in (churn_proc, steady_proc):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)
        lab.stop()


def _calibrate(steps: int = 3000) -> float:
    """Wall time of one MPC-fast step (N_P = 50, N_C = 5) of a bare Runner here [µs]."""
    from fjmpc_lab.engine.controllers import make_controller
    from fjmpc_lab.engine.params import PRESETS, JointParams
    from fjmpc_lab.engine.references import make_reference
    from fjmpc_lab.runs.simulate import Runner

    runner = Runner(make_controller(MPCFast.name, JointParams(), PRESETS[MPCFast.name]), make_reference("septic"))
    t0 = time.perf_counter()
    for _ in range(steps // 20):
        runner.advance(20)
    return round((time.perf_counter() - t0) / steps * 1e6, 2)

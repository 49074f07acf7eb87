"""What one tab's heavy work costs a bystander tab: ``fjmpc-lab bench --fairness``.

Each case puts a few tabs on the same server into a slow setup (a slow QP solver, a long
horizon, a lesson run, a flood of map requests, big sweeps) and measures a bystander tab,
a raw websocket client in a process of its own reading its frames: the largest gap between
two of its frames, how long its Reset click takes to apply, and its simulated time against
the wall clock. The lab's frame rate is 36 Hz: a healthy gap is under 0.1 s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from fjmpc_lab.devtools.rawclient import RawClient

FLOOD_INPUT = {
    "slider": "K",
    "dropdown": "solver",
    "text": "Q_y",
    "checkbox": "safety",
    "camera": "K",
    "garbage": "K",
}  #: the input each kind of flood sends values for (``rawclient._flood``)
CASES = ("osqp3", "mpc-full2", "lessons3", "maps100", "sweeps4", *(f"flood-{k}" for k in FLOOD_INPUT))
#: what each case does, for the table
WHAT = {
    "none": "no other tab (the baseline)",
    "osqp3": "3 tabs on MPC-fast with qpsolvers:osqp",
    "mpc-full2": "2 tabs on MPC-full, N_P = 200, N_C = 50, qpsolvers:osqp",
    "lessons3": "3 tabs with qpsolvers:osqp run a 20 s lesson step",
    "maps100": "1 tab asks for 100 validity maps (a new omega_n every 0.2 s)",
    "sweeps4": "4 tabs start a 144-run sweep each",
    **{f"flood-{k}": f"1 tab sends 10,000 {k} messages at once" for k in FLOOD_INPUT},
}


def _heavy(case: str, labs: list[Any]) -> Callable[[], None]:
    """Put ``labs`` (the heavy tabs) into the case's setup; returns what the case does during the window."""
    if case == "osqp3":
        for lb in labs:
            lb.session.set_value("solver", "qpsolvers:osqp")
    elif case == "mpc-full2":
        for lb in labs:
            s = lb.session
            s.set_value("controller", "mpc-full")
            s.set_value("N_P", 200)
            s.set_value("N_C", 50)
            s.set_value("solver", "qpsolvers:osqp")
    elif case == "lessons3":

        def run_lessons() -> None:
            for lb in labs:
                tab = lb.lessons
                tab.mailbox.put("lesson:setup", tab.set_up)
                tab.mailbox.put("lesson:osqp", lambda s=lb.session: s.set_value("solver", "qpsolvers:osqp"))
                tab.mailbox.put("lesson:run", tab.run)

        return run_lessons
    elif case == "maps100":

        def ask_maps() -> None:
            tab = labs[0]
            for i in range(100):
                tab.session.set_value("omega_n", 5.0 + 0.25 * i)
                tab.analysis.update(tab.session.joint, tab.session.gains)
                time.sleep(0.2)

        return ask_maps
    elif case == "sweeps4":

        def sweep() -> None:
            for lb in labs:
                lb.analysis.sweep.start()

        return sweep
    return lambda: None


def bench_fairness(case: str = "none", seconds: float = 20.0, *, heavy_tabs: int | None = None) -> dict[str, Any]:
    """Run ``case`` (``CASES``, or "none") on a fresh server for ``seconds`` [s]; the bystander's figures.

    Returns:
        ``max_gap_s`` and ``p99_gap_s`` (between the bystander's frames), ``reset_s`` (its
        Reset click, sent half-way, until its session is at rest again), ``rtf`` (its
        simulated time per wall second), and ``heavy_rtf`` (the heavy tabs', mean).
    """
    import threading

    from fjmpc_lab.app.infra.viser_adapter import handle_id
    from fjmpc_lab.app.server import LabServer

    flood = case[6:] if case.startswith("flood-") else None
    n = (
        heavy_tabs
        if heavy_tabs is not None
        else {"osqp3": 3, "mpc-full2": 2, "lessons3": 3, "maps100": 1, "sweeps4": 4, "none": 0}.get(case, 1)
    )
    lab = LabServer("127.0.0.1", 0)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    flooder = None
    if flood:  # (a process of its own, as a hostile tab would be)
        flooder = subprocess.Popen(
            [sys.executable, "-m", "fjmpc_lab.devtools.rawclient", "flood", str(lab.port), flood, "10000"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
    heavy = [] if flood else [RawClient(lab.port) for _ in range(n)]
    watcher = None
    try:
        labs = lab.wait_for_labs(n, timeout=60.0)
        act = _heavy(case, labs)
        if flooder is not None:

            def act() -> None:
                assert flooder.stdin is not None
                flooder.stdin.write(handle_id(labs[0].panel.inputs[FLOOD_INPUT[str(flood)]]) + "\n")
                flooder.stdin.flush()

        watcher = subprocess.Popen(
            [sys.executable, "-m", "fjmpc_lab.devtools.rawclient", "watch", str(lab.port), str(seconds + 3.0)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        (bystander,) = lab.wait_for_labs(n + 1, timeout=60.0)[n:]
        time.sleep(3.0)  # its page has arrived; the window starts
        assert watcher.stdin is not None
        watcher.stdin.write(f"{handle_id(bystander.panel.reset)} {3.0 + seconds / 2}\n")
        watcher.stdin.flush()
        runner0 = bystander.session.runner
        t_sim0, t_heavy0, w0 = bystander.session.t, [lb.session.t for lb in labs], time.monotonic()
        threading.Thread(target=act, daemon=True).start()
        reset_at, simulated, last = None, 0.0, t_sim0
        while time.monotonic() - w0 < seconds:
            if reset_at is None and bystander.session.runner is not runner0:
                reset_at, simulated, last = time.monotonic(), last - t_sim0, 0.0  # (its clock restarts at 0)
            elif reset_at is None:
                last = bystander.session.t
            time.sleep(0.002)
        simulated += bystander.session.t - (0.0 if reset_at else t_sim0)
        wall = time.monotonic() - w0
        out, _ = watcher.communicate(timeout=30.0)
        seen = json.loads(out.strip().splitlines()[-1])
        clicked = seen["clicked_at"]
        return {
            "case": case,
            "frames_hz": round(seen["frames"] / (seconds + 3.0), 1),
            "max_gap_s": round(seen["max_gap_s"], 3),
            "p99_gap_s": round(seen["p99_gap_s"], 3),
            "reset_s": None if reset_at is None or clicked is None else round(reset_at - clicked, 3),
            "rtf": round(simulated / wall, 3),
            "heavy_rtf": round(
                sum(lb.session.t - t0 for lb, t0 in zip(labs, t_heavy0, strict=True)) / max(n, 1) / wall, 3
            ),
        }
    finally:
        for proc in (watcher, flooder):
            if proc is not None and proc.poll() is None:
                proc.kill()
        for c in heavy:
            c.close()
        lab.stop()


def format_fairness(rows: list[dict[str, Any]]) -> str:
    """The table ``fjmpc-lab bench --fairness`` prints."""
    lines = [
        "| case | bystander's frames [Hz] | largest gap [s] | p99 gap [s] | its Reset [s] | its RTF "
        "| heavy tabs' RTF |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {WHAT[r['case']]} | {r['frames_hz']:.1f} | {r['max_gap_s']:.3f} | {r['p99_gap_s']:.3f} "
            f"| {r['reset_s']} | {r['rtf']:.3f} | {r['heavy_rtf']:.3f} |"
        )
    return "\n".join(lines)

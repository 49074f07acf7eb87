"""Benchmarks of the batch runner and the sweep (``fjmpc-lab bench --batch``).

The study both measure is a Monte-Carlo one: the 20 s MPC-fast chirp on true joints whose
stiffness is uniform within ±20 % of the model's 362 N·m/rad (the controller keeps the
model), so the runs differ and their torque bounds become active at different steps.

* ``batch_speed``: runs per second of that study, one ``simulate`` after another against
  one ``simulate_batch``, both pinned to one core;
* ``sweep_scaling``: the same study through ``run_sweep`` on a local Dask cluster of 1 and
  of 2 worker processes (started before the clock starts), and the scaling efficiency
  rate(2) / (2·rate(1)).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fjmpc_lab.engine.realism import Realism

K_MODEL = 362.0  #: the model's stiffness [N·m/rad]


def _realisms(n: int, spread: float = 0.2, seed: int = 1) -> list[Realism]:
    """n realisms with the true K uniform within ±spread of the model's (the ideal twin for 0)."""
    if not spread:
        return [Realism()] * n
    K = np.random.default_rng(seed).uniform((1 - spread) * K_MODEL, (1 + spread) * K_MODEL, n)
    return [Realism(K=float(k)) for k in K]


@contextlib.contextmanager
def one_core() -> Iterator[int | None]:
    """Pin this process to one of its cores while the block runs (if the OS allows it)."""
    if not hasattr(os, "sched_getaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before)


def batch_speed(runs: int = 256, single_runs: int = 5, spread: float = 0.2) -> dict[str, Any]:
    """Runs per second of the 20 s MPC-fast chirp study, single loop against one batch, on one core.

    Both are timed in CPU time, which other processes on a shared machine move far less than
    the wall clock: the single loop (one thread) by its thread's CPU time, the batch by the
    process's (its numpy may use BLAS threads). The process time would count the idle BLAS
    threads' spinning against the single loop too: it reads twice its wall time on a quiet
    machine. The single loop's figure is its fastest of ``single_runs`` runs. ``spread`` 0 makes
    every run the paper's chirp on the model (one plant for the batch: one matrix product a step).
    """
    from fjmpc_lab.engine.references import make_reference
    from fjmpc_lab.runs.batch import simulate_batch
    from fjmpc_lab.runs.simulate import simulate

    ref = make_reference("chirp")
    realisms = _realisms(runs, spread)
    with one_core() as core:
        simulate("mpc-fast", ref, duration=0.1)  # imports and first-call costs outside the clock
        cpu = []
        for r in realisms[:single_runs]:
            t0 = time.thread_time()
            simulate("mpc-fast", ref, realism=r)
            cpu.append(time.thread_time() - t0)
        single = min(cpu)
        t0, w0 = time.process_time(), time.perf_counter()
        simulate_batch("mpc-fast", ref, realisms=realisms)
        batch, wall = time.process_time() - t0, time.perf_counter() - w0
    return {
        "core": core,
        "runs": runs,
        "spread": spread,
        "single_s_per_run": single,
        "single_runs_per_s": 1.0 / single,
        "batch_s": batch,
        "batch_wall_s": wall,
        "batch_runs_per_s": runs / batch,
        "speedup": single * runs / batch,
    }


SPEC = """\
controllers = ["mpc-fast"]
reference = "chirp"
duration = 20.0
metrics = ["pos_rmse", "vel_rmse", "max_abs_tau_m_cmd"]

[random]
samples = {samples}
seed = 1
"plant.K" = {{ uniform = [289.6, 434.4] }}
"""


def sweep_scaling(runs: int = 512, workers: tuple[int, ...] = (1, 2), chunks: int = 4) -> list[dict[str, Any]]:
    """The study through ``run_sweep`` on local clusters of each size in ``workers``: runs per second."""
    from fjmpc_lab.runs.sweep import parse_spec, run_sweep
    from fjmpc_lab.runs.sweep_dask import local_cluster, quiet_dask

    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    text = SPEC.format(samples=runs)
    spec = parse_spec(tomllib.loads(text), text)
    rows = []
    for n in workers:
        with tempfile.TemporaryDirectory() as tmp, quiet_dask(), local_cluster(n) as cluster:  # SweepError: one line
            t0 = time.perf_counter()
            res = run_sweep(
                spec,
                Path(tmp) / "out",
                scheduler=cluster.scheduler_address,
                chunk=-(-runs // chunks),
                progress=False,
                figure=False,
            )
            wall = time.perf_counter() - t0
        rows.append({"workers": n, "runs": res.rows, "wall_s": wall, "runs_per_s": res.rows / wall})
    base = rows[0]["runs_per_s"] / rows[0]["workers"]
    for r in rows:
        r["efficiency"] = r["runs_per_s"] / (r["workers"] * base)
    return rows


def format_batch(speeds: list[dict[str, Any]], scaling: list[dict[str, Any]]) -> str:
    """The figures as ``fjmpc-lab bench --batch`` prints them."""
    lines = []
    for speed in speeds:
        what = (
            f"true K uniform within ±{speed['spread']:.0%} of the model's"
            if speed["spread"]
            else "every run on the model (one plant)"
        )
        lines += [
            f"20 s MPC-fast chirp, {what} (one core, CPU time):",
            f"  single loop: {speed['single_runs_per_s']:8.2f} runs/s ({speed['single_s_per_run'] * 1e3:.0f} ms CPU a "
            "run, the fastest of 5)",
            f"  batch of {speed['runs']}: {speed['batch_runs_per_s']:8.2f} runs/s ({speed['batch_s']:.1f} s CPU, "
            f"{speed['batch_wall_s']:.1f} s wall), {speed['speedup']:.1f}x the single loop",
        ]
    lines.append("Sweep of the ±20 % study on a local Dask cluster (one process per worker, wall time):")
    for r in scaling:
        label = f"{r['workers']} worker{'s' if r['workers'] > 1 else ''}"
        lines.append(
            f"  {label:<9}: {r['runs']} runs in {r['wall_s']:.1f} s, {r['runs_per_s']:.1f} runs/s,"
            f" scaling efficiency {r['efficiency']:.0%}"
        )
    return "\n".join(lines)


__all__ = ["batch_speed", "format_batch", "one_core", "sweep_scaling"]

"""Benchmarks behind ``fjmpc-lab bench``: loop speed and QP solve times on this machine.

Timings live here, not in the tests. Each figure is measured, printed and returned.
"""

from __future__ import annotations

import contextlib
import io
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from fjmpc_lab.controllers import CONTROLLERS, PRESETS
from fjmpc_lab.controllers.mpc import CondensedMPC
from fjmpc_lab.controllers.mpc_fast import MPCFast
from fjmpc_lab.params import JointParams
from fjmpc_lab.references import make_reference
from fjmpc_lab.simulate import simulate
from fjmpc_lab.solvers import DEFAULT_SOLVER, available_solvers, make_backend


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

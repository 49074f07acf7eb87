"""Real-time feasibility of the MPCs over N_P × N_C (paper Fig. 4), measured on this machine.

For each MPC structure (the registered controllers with an ``mpc_structure``, in its
``order``) and each (N_P, N_C) of the grid the controller is built with
``make_controller`` (the QP's Hessian H is fixed per parameter set), run on a short step
response so that its QPs are realistic (bounds active during the transient, inactive
later), and the linear terms f with bounds (lb, ub) it handed to its backend are recorded.
Each installed solver (``fjmpc_lab.engine.solvers.available_solvers()``) is then built for the same
H and timed on those recorded problems with ``backend.solve(f, lb, ub)``: the wall time the
backend reports (that is, what the lab shows against the 1 ms deadline). The time of one
whole controller step (``compute``, with the default solver) is recorded too. A solver that
counts its work (qpOASES: working-set iterations, ``QpoasesBackend.iterations``) also gives
its iterations on the recorded problems (``solver_iterations``): a count that the load of a
shared machine does not move, beside the host time that it does.

Feasible (decision, README "Model notes"): the p99 of the QP solve time is at most
``MARGIN`` · Ts (half the 1 ms period: the rest of the period is left to the estimator,
the communication and the scheduling jitter of a real-time loop, which this Python process
does not model). The bound is a parameter of ``feasible``.

Work is bounded: each (structure, N_P, N_C, solver) cell times at most ``max_samples``
problems and stops after ``budget_s`` seconds (never fewer than ``min_samples``), so a
slow solver's p99 is close to its maximum over few samples; a solver far over the limit
is not timed at larger N_C (see ``feasibility_map``). Timings are wall times of a Python
process on a shared machine: isolated outliers of a few ms (scheduling) show up in p99.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol, cast

import numpy as np

from fjmpc_lab.engine.controllers import PRESETS, ControlOutput, make_controller
from fjmpc_lab.engine.controllers.base import RefRows
from fjmpc_lab.engine.controllers.registry import mpc_structures
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.references import Step
from fjmpc_lab.engine.safety import SafetyEnvelope
from fjmpc_lab.engine.solvers import QPResult, available_solvers, counts_iterations, make_backend
from fjmpc_lab.runs.simulate import Runner

#: the MPC structures registered when this module was imported (``mpc_structures()`` is read at use)
STRUCTURES: tuple[str, ...] = mpc_structures()
N_P_GRID = (10, 20, 50, 100, 200, 400)
N_C_GRID = (1, 2, 5, 10, 20, 50, 100, 200)
MARGIN = 0.5  #: feasible if p99 solve time ≤ MARGIN · Ts


class _Backend(Protocol):
    """What ``CondensedMPC`` asks of its QP backend (``fjmpc_lab.engine.solvers``' backends, or a ``_Recorder``)."""

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult: ...


class _CountingBackend(_Backend, Protocol):
    """A backend that reports the iterations of its last solve (``QpoasesBackend``)."""

    def iterations(self) -> int: ...


class _RecordableMPC(Protocol):
    """The part of ``CondensedMPC`` used here, with a backend that may be any ``_Backend``."""

    H: np.ndarray
    backend: _Backend
    exact_check: bool


class _MPCController(Protocol):
    """A controller with an ``mpc_structure``: its QP is the ``CondensedMPC`` in ``mpc``."""

    mpc: _RecordableMPC


class _Recorder:
    """Stands in for a backend: solves with the real one and keeps (f, lb, ub)."""

    def __init__(self, backend: _Backend) -> None:
        self.backend = backend
        self.problems: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult:
        self.problems.append((f.copy(), lb.copy(), ub.copy()))
        return self.backend.solve(f, lb, ub)


def record_problems(
    structure: str, joint: JointParams, gains: Gains, steps: int = 200
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray, np.ndarray]], np.ndarray]:
    """H, the QPs (f, lb, ub) of a 0.26 rad step response, and each step's compute time [s].

    First run: the controller as the engine runs it by default (with its unconstrained
    shortcut, ``CondensedMPC.exact_check``), each ``compute`` timed. Second run, from rest
    again: every step through the backend, recording its (f, lb, ub); the solution is the
    same, exact, either way. The controllers keep no state between steps.
    """
    ctrl = make_controller(structure, joint, gains)
    ref = Step(0.26, 0.0, 1.0)
    compute = ctrl.compute
    times: list[float] = []

    def timed(x: Sequence[float], r: RefRows) -> ControlOutput:
        t0 = time.perf_counter()
        out = compute(x, r)
        times.append(time.perf_counter() - t0)
        return out

    # instance attribute shadows the method for this run only (a deliberate monkeypatch)
    ctrl.compute = timed  # type: ignore[method-assign]
    Runner(ctrl, ref, safety=SafetyEnvelope(enabled=False)).advance(steps)
    del ctrl.compute
    # every structure is an MPC controller, whose ``mpc`` is a CondensedMPC
    mpc = cast(_MPCController, ctrl).mpc
    rec = _Recorder(mpc.backend)
    backend, check = mpc.backend, mpc.exact_check
    mpc.backend, mpc.exact_check = rec, False  # this object only; nothing in the engine changes
    try:
        Runner(ctrl, ref, safety=SafetyEnvelope(enabled=False)).advance(steps)
    finally:
        mpc.backend, mpc.exact_check = backend, check
    return mpc.H, rec.problems, np.asarray(times)


def time_solver(
    solver: str,
    H: np.ndarray,
    problems: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    *,
    max_samples: int = 300,
    min_samples: int = 20,
    budget_s: float = 0.05,
) -> np.ndarray:
    """Solve times [s] of ``solver`` on the recorded problems (NaN where it found nothing)."""
    backend = make_backend(solver, H)
    backend.solve(*problems[0])  # warm up (imports, first allocation)
    out: list[float] = []
    was_enabled = gc.isenabled()
    gc.disable()  # a collection pause is not the solver's time
    try:
        _time_loop(backend, problems, out, max_samples, min_samples, budget_s)
    finally:
        if was_enabled:
            gc.enable()
    return np.asarray(out)


def solver_iterations(
    solver: str, H: np.ndarray, problems: list[tuple[np.ndarray, np.ndarray, np.ndarray]], *, max_samples: int = 100
) -> np.ndarray | None:
    """Iterations of ``solver`` on (at most ``max_samples``, evenly spread) recorded problems, in
    their order; None if the solver does not count them. NaN where it found no solution."""
    if not counts_iterations(solver):
        return None
    counting = cast(_CountingBackend, make_backend(solver, H))
    out = []
    for f, lb, ub in problems[:: max(1, -(-len(problems) // max_samples))]:
        x, _ = counting.solve(f, lb, ub)
        out.append(float(counting.iterations()) if x is not None else np.nan)
    return np.asarray(out)


def _time_loop(backend, problems, out, max_samples, min_samples, budget_s) -> None:  # noqa: ANN001
    start = time.perf_counter()
    for i in range(max_samples):
        f, lb, ub = problems[i % len(problems)]
        try:
            x, seconds = backend.solve(f, lb, ub)
        except Exception:  # a failing backend is a measurement, not a crash
            x, seconds = None, np.nan
        out.append(seconds if x is not None else np.nan)
        if i + 1 >= min_samples and time.perf_counter() - start > budget_s:
            break


@dataclass(frozen=True)
class FeasibilityMap:
    """Solve-time statistics [s], shape (structures, solvers, len(N_P), len(N_C)); NaN = N_C > N_P.

    Attributes:
        structures, solvers, N_P, N_C: the axes.
        median, p99: QP solve time of each cell [s].
        failures: share of recorded problems the solver returned no solution for.
        step_median, step_p99: one whole ``compute`` with the default solver [s],
            shape (structures, len(N_P), len(N_C)).
        Ts: control period [s]; margin: feasible if p99 ≤ margin · Ts.
        iterations_median, iterations_max: the solver's iterations per QP where it counts
            them (qpoases), else NaN; same shape as ``median``. None: not measured.
    """

    structures: tuple[str, ...]
    solvers: tuple[str, ...]
    N_P: tuple[int, ...]
    N_C: tuple[int, ...]
    median: np.ndarray
    p99: np.ndarray
    failures: np.ndarray
    step_median: np.ndarray
    step_p99: np.ndarray
    Ts: float
    margin: float = MARGIN
    iterations_median: np.ndarray | None = None
    iterations_max: np.ndarray | None = None

    def feasible(self, margin: float | None = None) -> np.ndarray:
        """p99 ≤ margin · Ts per cell (False where not measured)."""
        m = self.margin if margin is None else margin
        with np.errstate(invalid="ignore"):
            return np.nan_to_num(self.p99, nan=np.inf) <= m * self.Ts

    def border(self, s: int, v: int, margin: float | None = None) -> np.ndarray:
        """Per N_P (row), the largest N_C index up to which every cell of structure ``s`` and
        solver ``v`` is feasible (−1: not even the first), with N_C in ascending order.

        The map's border is drawn after it, so it never encloses an infeasible cell: on a busy
        machine one cell in the middle of a row can miss (a scheduling outlier in its p99)
        while larger N_C pass; those lie outside the border (the same QP grows with N_C, so a
        cell is only as usable as every smaller one)."""
        ok = self.feasible(margin)[s, v][:, np.argsort(self.N_C)]
        run = np.cumprod(ok, axis=1)  # 1 while every cell so far is feasible
        last = run.sum(axis=1) - 1
        order = np.argsort(self.N_C)
        return np.where(last >= 0, order[np.maximum(last, 0)], -1)

    def rows(self) -> list[dict[str, object]]:
        """One row per measured cell, for CSV."""
        ok = self.feasible()
        nan = np.full(self.median.shape, np.nan)
        it_med = nan if self.iterations_median is None else self.iterations_median
        it_max = nan if self.iterations_max is None else self.iterations_max
        out = []
        for s, st in enumerate(self.structures):
            for v, solver in enumerate(self.solvers):
                for a, n_p in enumerate(self.N_P):
                    for b, n_c in enumerate(self.N_C):
                        if np.isnan(self.median[s, v, a, b]):
                            continue
                        out.append(
                            {
                                "structure": st,
                                "solver": solver,
                                "N_P": n_p,
                                "N_C": n_c,
                                "median_us": self.median[s, v, a, b] * 1e6,
                                "p99_us": self.p99[s, v, a, b] * 1e6,
                                "failures": self.failures[s, v, a, b],
                                "step_median_us": self.step_median[s, a, b] * 1e6,
                                "step_p99_us": self.step_p99[s, a, b] * 1e6,
                                "iterations_median": it_med[s, v, a, b],
                                "iterations_max": it_max[s, v, a, b],
                                "feasible": bool(ok[s, v, a, b]),
                            }
                        )
        return out


def outside_veil(top: np.ndarray, shape: tuple[int, int], alpha: float = 0.6) -> np.ndarray:
    """RGBA (rows, columns, 4) to draw over a map: white at ``alpha`` on the cells right of the
    border ``top`` (per row, the last column inside), clear inside, so the inside reads at once."""
    veil = np.zeros(shape + (4,))
    cols = np.arange(shape[1])[None, :]
    veil[cols > np.asarray(top)[:, None]] = (1.0, 1.0, 1.0, alpha)
    return veil


def border_line(top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the line around the cells (row a, columns 0..top[a]) of a map drawn with cell
    centres at integers (``FeasibilityMap.border``): up each row's right edge, across at the
    rows' boundaries."""
    x = np.repeat(np.asarray(top, float) + 0.5, 2)
    y = np.repeat(np.arange(len(top) + 1) - 0.5, 2)[1:-1]
    return x, y


def feasibility_map(
    structures: tuple[str, ...] | None = None,
    N_P: tuple[int, ...] = N_P_GRID,
    N_C: tuple[int, ...] = N_C_GRID,
    solvers: tuple[str, ...] | None = None,
    *,
    joint: JointParams | None = None,
    record_steps: int = 200,
    budget_s: float = 0.03,
    min_samples: int = 10,
    skip_factor: float = 5.0,
    iteration_samples: int = 100,
    progress: Callable[[float], None] | None = None,
) -> FeasibilityMap:
    """Measure every cell of the grid (see the module docstring).

    To bound the time, a solver whose median already exceeds ``skip_factor`` × the limit at
    some N_C is not timed at larger N_C for the same structure and N_P (QP size grows with
    N_C only); those cells are inf (infeasible) with ``failures`` NaN. ``structures``:
    controller names, every registered MPC structure (``mpc_structures()``) if None. The
    iterations of a counting solver are read on ``iteration_samples`` recorded problems.
    """
    structures = mpc_structures() if structures is None else tuple(structures)
    j = joint or JointParams()
    solvers = tuple(solvers or available_solvers())
    shape = (len(structures), len(solvers), len(N_P), len(N_C))
    med, p99, fail, it_med, it_max = (np.full(shape, np.nan) for _ in range(5))
    smed, sp99 = np.full(shape[:1] + shape[2:], np.nan), np.full(shape[:1] + shape[2:], np.nan)
    order = np.argsort(N_C)
    cells = [(s, a, int(b)) for s in range(len(structures)) for a in range(len(N_P)) for b in order if N_C[b] <= N_P[a]]
    limit = MARGIN * j.Ts
    skip: set[tuple[int, int, int]] = set()
    for done, (s, a, b) in enumerate(cells):
        gains = replace(PRESETS[structures[s]], N_P=N_P[a], N_C=N_C[b])
        H, problems, step_t = record_problems(structures[s], j, gains, record_steps)
        smed[s, a, b], sp99[s, a, b] = np.median(step_t), np.percentile(step_t, 99)
        for v, solver in enumerate(solvers):
            if (s, v, a) in skip:
                med[s, v, a, b] = p99[s, v, a, b] = np.inf
                continue
            t = time_solver(solver, H, problems, budget_s=budget_s, min_samples=min_samples)
            good = t[np.isfinite(t)]
            fail[s, v, a, b] = 1.0 - len(good) / len(t)
            if len(good):
                med[s, v, a, b], p99[s, v, a, b] = np.median(good), np.percentile(good, 99)
            else:
                med[s, v, a, b] = p99[s, v, a, b] = np.inf
            its = solver_iterations(solver, H, problems, max_samples=iteration_samples)
            if its is not None and np.any(np.isfinite(its)):
                it_med[s, v, a, b], it_max[s, v, a, b] = np.nanmedian(its), np.nanmax(its)
            if med[s, v, a, b] > skip_factor * limit:
                skip.add((s, v, a))
        if progress is not None:
            progress((done + 1) / len(cells))
    return FeasibilityMap(
        tuple(structures),
        solvers,
        tuple(N_P),
        tuple(N_C),
        med,
        p99,
        fail,
        smed,
        sp99,
        j.Ts,
        iterations_median=it_med,
        iterations_max=it_max,
    )


__all__ = [
    "MARGIN",
    "N_C_GRID",
    "N_P_GRID",
    "STRUCTURES",
    "FeasibilityMap",
    "border_line",
    "outside_veil",
    "feasibility_map",
    "record_problems",
    "solver_iterations",
    "time_solver",
]

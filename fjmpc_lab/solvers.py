"""QP backends for the MPCs: min ½UᵀHU + fᵀU subject to lb ≤ U ≤ ub.

H is fixed per parameter change, so each backend is built once with H and then solves
for a new (f, lb, ub) every step. ``daqp`` (the default) keeps a DAQP workspace and
updates only f and the bounds: exact and the fastest here (DESIGN.md §6). Every other
name is a qpsolvers backend, called through ``qpsolvers.solve_problem`` each step as a
user of that library would; their solve times include qpsolvers' own overhead.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from fjmpc_lab.errors import ParameterError

DEFAULT_SOLVER = "daqp"


class QPResult(NamedTuple):
    """Solution of one QP: x (None if not found), wall time of the solve [s]."""

    x: np.ndarray | None
    seconds: float


def qpsolvers_backends() -> tuple[str, ...]:
    """Names of the qpsolvers backends installed here."""
    import qpsolvers

    return tuple(sorted(qpsolvers.available_solvers))


def available_solvers() -> tuple[str, ...]:
    """Every selectable solver name: the default first, then the qpsolvers backends."""
    return (DEFAULT_SOLVER,) + tuple(f"qpsolvers:{n}" for n in qpsolvers_backends())


def check_solver(name: object) -> str:
    """Return ``name`` if it is a selectable solver, else raise ParameterError."""
    if isinstance(name, str):
        if name == DEFAULT_SOLVER:
            return name
        if name.startswith("qpsolvers:") and name.removeprefix("qpsolvers:") in qpsolvers_backends():
            return name
    raise ParameterError("solver", "one of " + ", ".join(available_solvers()), name)


class DaqpBackend:
    """DAQP workspace set up once with H; each solve updates f and the bounds only."""

    def __init__(self, H: np.ndarray) -> None:
        import daqp

        n = H.shape[0]
        self._model = daqp.Model()
        inf = np.full(n, 1e30)
        flag, _ = self._model.setup(np.ascontiguousarray(H), np.zeros(n), np.zeros((0, n)), inf, -inf)
        if flag < 0:
            raise ParameterError("Q_u", "large enough to keep the MPC Hessian positive definite")

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult:
        clock = time.perf_counter
        t0 = clock()
        model = self._model
        model.update(f=f, bupper=ub, blower=lb)
        x, _, flag, _ = model.solve()
        return QPResult(x if flag > 0 else None, clock() - t0)


class QpsolversBackend:
    """Any qpsolvers backend, through ``qpsolvers.solve_problem`` each call."""

    def __init__(self, H: np.ndarray, name: str) -> None:
        import qpsolvers

        self._qpsolvers = qpsolvers
        # sparse-only backends get H as CSC, as qpsolvers advises (else it converts every call)
        if name in qpsolvers.sparse_solvers and name not in qpsolvers.dense_solvers:
            from scipy.sparse import csc_matrix

            H = csc_matrix(H)
        self._H = H
        self._name = name

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QPResult:
        qp = self._qpsolvers
        t0 = time.perf_counter()
        sol = qp.solve_problem(qp.Problem(self._H, f, lb=lb, ub=ub), solver=self._name)
        dt = time.perf_counter() - t0
        ok = sol.found and sol.x is not None and bool(np.all(np.isfinite(sol.x)))
        return QPResult(sol.x if ok else None, dt)


def make_backend(name: str, H: np.ndarray) -> DaqpBackend | QpsolversBackend:
    """Build the backend ``name`` for the fixed Hessian ``H``."""
    check_solver(name)
    if name == DEFAULT_SOLVER:
        return DaqpBackend(H)
    return QpsolversBackend(H, name.removeprefix("qpsolvers:"))

"""The condensed MPC of ``fjmpc_lab.engine.controllers.mpc`` for m inputs: one QP of m·N_C variables.

``CondensedMPC`` (the single joint's) has one input; the arm's MPC-full and MPC-slow drive all
n joints with one coupled model, so their decision vector stacks the inputs of each step,
U = [u_0; u_1; …; u_{N_C−1}] (u_j ∈ ℝᵐ, held after N_C). Prediction Z = Φz + ΓU, the cost
(24)-(26) with Q_u on every entry of U, the Riccati terminal weight for R = Q_u·I_m, and the
QP min ½UᵀHU + fᵀU, lb ≤ U ≤ ub, are the joint's; so are ``linear_term`` and ``solve`` (the
exact unconstrained check, then the backend), inherited.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import solve_discrete_are

from fjmpc_lab.engine.controllers.mpc import CondensedMPC
from fjmpc_lab.engine.solvers import DEFAULT_SOLVER, make_backend
from fjmpc_lab.errors import ParameterError


def prediction_matrices(Ad: np.ndarray, Bd: np.ndarray, N_P: int, N_C: int) -> tuple[np.ndarray, np.ndarray]:
    """Φ (N_P·s × s) and Γ (N_P·s × N_C·m) for s states and m inputs, held after N_C steps."""
    s, m = Bd.shape
    powers = np.empty((N_P + 1, s, s))
    powers[0] = np.eye(s)
    for j in range(N_P):
        powers[j + 1] = Ad @ powers[j]
    impulse = powers[:N_P] @ Bd  # A^k B, k = 0..N_P−1
    held = np.cumsum(impulse, axis=0)  # Σ_{k' ≤ k} A^k' B: the input held from N_C − 1 on
    Gamma = np.zeros((N_P, s, N_C, m))
    for c in range(N_C):  # z_j sees u_c through A^(j−1−c) B; the last column sums the held input
        Gamma[c:, :, c] = impulse[: N_P - c] if c < N_C - 1 else held[: N_P - c]
    return powers[1:].reshape(N_P * s, s), Gamma.reshape(N_P * s, N_C * m)


class MultiInputMPC(CondensedMPC):
    """The QP of a model with m inputs (shapes: Ad (s, s), Bd (s, m), C (n_y, s), S (s, w) or None,
    w the width of a reference row: 3m for [q_d, q̇_d, q̈_d], s for a reference state).

    Args as ``CondensedMPC``'s; Q_u is one weight per input [1/(N·m)²] (m of them, or one for
    all), the same at every step of N_C; P: the terminal weight to use (with ``terminal``)
    instead of solving the Riccati equation for this model.
    """

    def __init__(
        self,
        Ad: np.ndarray,
        Bd: np.ndarray,
        C: np.ndarray,
        *,
        Q_y: tuple[float, ...],
        Q_u: float | np.ndarray,
        N_P: int,
        N_C: int,
        S: np.ndarray | None,
        terminal: bool,
        solver: str,
        hold: bool = False,
        P: np.ndarray | None = None,
    ) -> None:
        s, m = Bd.shape
        if len(Q_y) != C.shape[0]:
            raise ParameterError("Q_y", f"a list of {C.shape[0]} weights for this controller", Q_y)
        Wy = C.T @ np.diag(Q_y) @ C
        R = np.diag(np.broadcast_to(np.asarray(Q_u, float), (m,)))
        self.P = P if terminal else None
        if terminal and P is None:
            try:
                with warnings.catch_warnings(), np.errstate(all="ignore"):
                    warnings.simplefilter("ignore")
                    self.P = solve_discrete_are(Ad, Bd, Wy, R)
                if not np.all(np.isfinite(self.P)):
                    raise ValueError("non-finite Riccati solution")
            except (ValueError, np.linalg.LinAlgError):
                raise ParameterError(
                    "terminal_cost",
                    "false for this arm and these weights: the discrete Riccati equation has no "
                    "stabilising solution (look at K, B and Q_y, Q_u)",
                    True,
                ) from None
        Phi, Gamma = prediction_matrices(Ad, Bd, N_P, N_C)
        # W = blockdiag(Wy, …, Wy, P): ΓᵀW by blocks, never the (N_P·s)² matrix
        G3 = Gamma.reshape(N_P, s, N_C * m)
        WG = np.einsum("ab,jbc->jac", Wy, G3)
        if self.P is not None:
            WG[-1] = self.P @ G3[-1]
        GtW = WG.reshape(N_P * s, N_C * m).T  # (ΓᵀW) since W is symmetric
        self.H = 2.0 * (GtW @ Gamma + np.kron(np.eye(N_C), R))
        self.H = 0.5 * (self.H + self.H.T)
        self.Fz = 2.0 * GtW @ Phi
        self.Fr = None
        if S is not None:  # −2ΓᵀW(I ⊗ S), or (1 ⊗ S) for the row r_0 held, by blocks (no kron)
            per_row = np.einsum("ujs,sr->ujr", GtW.reshape(N_C * m, N_P, s), S)  # ΓᵀW_j S for each z_j
            self.Fr = -2.0 * (per_row.sum(axis=1) if hold else per_row.reshape(N_C * m, N_P * S.shape[1]))
        self.H_inv = np.linalg.inv(self.H)
        self.N_C, self.N_P, self.n, self.m = N_C, N_P, s, m
        self.Phi, self.Gamma, self.S = Phi, Gamma, S
        self.solver = solver
        self.backend = make_backend(solver, self.H)
        self.lb = np.empty(N_C * m)
        self.ub = np.empty(N_C * m)
        self.exact_check = solver == DEFAULT_SOLVER
        G = -(self.H_inv @ self.Fz)
        self.unconstrained = lambda z: (G @ np.asarray(z, float)).tolist()  # (not the joint's straight-line rows)
        self._f = np.empty(N_C * m)

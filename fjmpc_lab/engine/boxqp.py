"""Many box-constrained QPs at once: min ½UᵀHU + fᵀU s.t. lb ≤ U ≤ ub, H ≻ 0, one per row.

The batch runner (``fjmpc_lab.runs.batch``) meets these for the runs whose unconstrained MPC
step leaves the torque bounds; one backend call per run and step (DAQP, about 9 µs here
with its Python wrapping) cost more than the vectorised step of every run. This solves
them together by the primal-dual active-set method for box constraints (Hintermüller,
Ito and Kunisch, SIAM J. Optim. 13(3), 2003): with the gradient λ = HU + f and c_i = 1/H_ii,

    lower set  L = {i : U_i − c_i λ_i < lb_i},   upper set  A = {i : U_i − c_i λ_i > ub_i},

U fixed to its bound on L ∪ A and the rest solving H_FF U_F = −(f_F + H_F,L∪A U_L∪A), until
the sets repeat. Started from the unconstrained minimiser's violations, the QPs of the
paper's MPCs (N_C = 5) settle in two or three iterations. A row whose sets have settled
satisfies the KKT conditions of the QP (checked, with a rounding tolerance), so its U is the
QP's unique minimiser, what an exact active-set solver such as DAQP returns; a row that has
not settled after ``iterations`` is reported, for its own backend to solve.
"""

from __future__ import annotations

import numpy as np


def box_qp(
    H: np.ndarray,
    f: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    U: np.ndarray,
    iterations: int = 12,
    cache: dict[int, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve each row's QP; returns U (m, N) and which rows are solved (m,).

    Args:
        H: Hessians, (m, N, N), each symmetric positive definite; or one (N, N) for every
            row (a batch whose controllers share their model): then each iteration inverts
            the reduced system once per active set met, not once per row.
        f: linear terms, (m, N).
        lb, ub: bounds, (m, N), lb ≤ ub.
        U: a start, (m, N): the unconstrained minimisers −H⁻¹f.
        iterations: active-set updates before a row is given up.
        cache: with a shared H, the inverses met so far by active set (kept by the caller
            from call to call: the same few sets recur step after step).
    """
    m, N = f.shape
    if iterations < 1:
        return U, np.zeros(m, bool)
    shared = H.ndim == 2
    c = 1.0 / (np.diag(H) if shared else np.einsum("mii->mi", H))
    lower, upper = U < lb, U > ub
    eye = np.eye(N)
    bits = 1 << np.arange(N)
    inverses: dict[int, np.ndarray] = {} if cache is None else cache
    for _ in range(iterations):
        fixed = lower | upper
        # the rows of the fixed entries replaced by U_i = bound: A U = b per QP
        b = np.where(lower, lb, np.where(upper, ub, -f))
        if shared:
            U = _solve_shared(H, fixed, b, eye, bits, inverses)
            lam = U @ H.T + f
        else:
            A = np.where(fixed[:, :, None], eye, H)
            U = np.linalg.solve(A, b[:, :, None])[:, :, 0]
            lam = np.einsum("mij,mj->mi", H, U) + f
        trial = U - c * lam
        new_lower, new_upper = trial < lb, trial > ub
        settled = np.all(new_lower == lower, axis=1) & np.all(new_upper == upper, axis=1)
        lower, upper = new_lower, new_upper
        if settled.all():
            break
    # the KKT conditions of the settled rows, to rounding
    scale = np.abs(lam).max(axis=1, keepdims=True) + np.abs(f).max(axis=1, keepdims=True) + 1.0
    tol = 1e-9 * (1.0 + np.maximum(np.abs(lb), np.abs(ub)))
    free = ~(lower | upper)
    ok = np.all(~free | ((U >= lb - tol) & (U <= ub + tol) & (np.abs(lam) <= 1e-9 * scale)), axis=1)
    ok &= np.all(~lower | (lam >= -1e-9 * scale), axis=1) & np.all(~upper | (lam <= 1e-9 * scale), axis=1)
    return U, settled & ok


def _solve_shared(
    H: np.ndarray, fixed: np.ndarray, b: np.ndarray, eye: np.ndarray, bits: np.ndarray, inverses: dict[int, np.ndarray]
) -> np.ndarray:
    """A U = b for every row, A = H with its fixed rows replaced by the identity's: the rows
    that share a fixed set share A, so each distinct A is inverted once (a few per call)."""
    code = fixed @ bits
    first = int(code[0])
    if np.all(code == first):  # one active set for every row: one product
        return b @ _inverse(H, fixed[0], first, eye, inverses).T
    U = np.empty_like(b)
    sets, which = np.unique(code, return_inverse=True)
    for j, key in enumerate(sets.tolist()):
        rows = np.flatnonzero(which == j)
        U[rows] = b[rows] @ _inverse(H, fixed[rows[0]], key, eye, inverses).T
    return U


def _inverse(
    H: np.ndarray, fixed: np.ndarray, key: int, eye: np.ndarray, inverses: dict[int, np.ndarray]
) -> np.ndarray:
    inv = inverses.get(key)
    if inv is None:
        inv = inverses[key] = np.linalg.inv(np.where(fixed[:, None], eye, H))
    return inv


__all__ = ["box_qp"]

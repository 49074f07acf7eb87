"""The MPCs' QP on arrays of runs: what the array laws of the three structures share.

Per run the QP (``CondensedMPC``) has the unconstrained minimiser U* = −H⁻¹f = G_z z + G_r r
with G = −H⁻¹[F_z, F_r]; the runs' G are stacked so U* of every run is a few array
operations. Where U* satisfies a run's bounds it is that run's QP solution exactly (H ≻ 0);
the runs whose U* leaves the bounds solve their QPs together (``fjmpc_lab.engine.boxqp``:
an exact active-set method, the minimiser DAQP returns, to rounding), and a run it does not
settle goes through its own controller's ``compute`` with its own backend, as does every
run with a solver other than DAQP (a single run calls that one every step, so the batch
does too).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np

from fjmpc_lab.engine.boxqp import box_qp
from fjmpc_lab.engine.controllers.arrays import ArrayLaw, Out
from fjmpc_lab.engine.controllers.mpc import MPCController

M = TypeVar("M", bound=MPCController)


class QPArrays(ArrayLaw[M]):
    """The MPCs' U* per run and the QP only where U* leaves the bounds.

    Arrays have the runs last (U* is N_C × runs), so the per-run reductions over N_C are
    fast. With one reference for the batch (``R``), G_r r_future is a matrix product for a
    block of steps at once (``BLOCK``).
    """

    BLOCK = 256  #: steps of the reference term computed at once
    BOX_ITERATIONS = 12  #: active-set updates of ``box_qp`` before a run goes to its own backend

    def __init__(self, ctrls: Sequence[M], R: np.ndarray | None = None) -> None:
        super().__init__(ctrls, R)
        mpcs = [c.mpc for c in ctrls]
        self.H = np.stack([m.H for m in mpcs])  # (n, N_C, N_C)
        H_inv = np.stack([m.H_inv for m in mpcs])
        self.N_C = H_inv.shape[1]
        self.Gz = np.ascontiguousarray(-np.einsum("icd,idz->czi", H_inv, np.stack([m.Fz for m in mpcs])))
        self.Gr: np.ndarray | None = None
        Fr = [m.Fr for m in mpcs if m.Fr is not None]  # every run's or none (one structure)
        if Fr:
            Gr = -np.einsum("icd,idm->mci", H_inv, np.stack(Fr))  # (m, N_C, n)
            self.Gr = np.ascontiguousarray(Gr.reshape(Gr.shape[0], -1))  # (m, N_C·n): one product per step block
        self.exact = mpcs[0].exact_check
        # one model for every run (runs differ in the true plant, reference or sensors): one H
        self.H1 = self.H[0] if bool(np.all(self.H == self.H[0])) else None
        self._inverses: dict[int, np.ndarray] = {}  # box_qp's reduced inverses of H1, by active set
        self.first = ctrls[0].first
        self._block: tuple[int, np.ndarray] | None = None

    def _reference_term(self, r: np.ndarray, k: int) -> np.ndarray:
        """G_r r_future of step k, (N_C, n)."""
        assert self.Gr is not None
        n = self.n
        if self.R is None:  # one reference per run: the rows of each run
            fut = r[:, self.first :].reshape(n, -1)  # (n, m)
            return np.einsum("mcn,nm->cn", self.Gr.reshape(-1, self.N_C, n), fut)
        if self._block is None or not self._block[0] <= k < self._block[0] + self.BLOCK:
            R, lo, hi = self.R, self.first, self.ctrls[0].preview + 1
            stop = min(k + self.BLOCK, len(R) - hi)  # the steps R covers
            W = np.stack([R[j + lo : j + hi].ravel() for j in range(k, stop)])  # (B, m)
            self._block = (k, (W @ self.Gr).reshape(stop - k, self.N_C, n))
        return self._block[1][k - self._block[0]]

    def unconstrained(self, z: np.ndarray, r: np.ndarray, k: int) -> np.ndarray:
        """U* per run, shape (N_C, n); z is (n_z, n)."""
        Gz = self.Gz
        U = Gz[:, 0] * z[0]
        for j in range(1, z.shape[0]):
            U += Gz[:, j] * z[j]
        if self.Gr is not None:
            U += self._reference_term(r, k)
        return U

    def constrained(
        self, U: np.ndarray, lb: np.ndarray, ub: np.ndarray, inside: np.ndarray, alive: np.ndarray
    ) -> np.ndarray:
        """Replace U* by the QP's solution in the live runs where it leaves [lb, ub] (each (N_C, n));
        returns the runs left to their own ``compute``: every live one for a solver other than
        DAQP (a single run calls it every step), else those ``box_qp`` did not settle."""
        if not self.exact:
            return np.flatnonzero(alive)
        idx = np.flatnonzero(alive & ~inside)
        if not idx.size:
            return idx
        Ui = U[:, idx].T
        if self.H1 is not None:
            H: np.ndarray = self.H1
            f = -(Ui @ H.T)  # U* = −H⁻¹f
        else:
            H = self.H[idx]
            f = -np.einsum("mij,mj->mi", H, Ui)
        Us, ok = box_qp(
            H,
            f,
            np.broadcast_to(lb, U.shape)[:, idx].T,
            np.broadcast_to(ub, U.shape)[:, idx].T,
            Ui,
            self.BOX_ITERATIONS,
            self._inverses,
        )
        U[:, idx[ok]] = Us[ok].T
        return idx[~ok]

    def finish(
        self,
        own: np.ndarray,
        alive: np.ndarray,
        seconds: float,
        y: tuple[np.ndarray, ...],
        r: np.ndarray,
        out: list[np.ndarray],
    ) -> Out:
        """``out`` from U (vectorised), the batch's time [s] shared among the live runs; the runs
        ``own`` through their own ``compute``."""
        live = max(int(alive.sum()), 1)
        out[3][:] = seconds / live
        self.each(y, r, own, out)
        return out[0], out[1], out[2], out[3], out[4]


__all__ = ["QPArrays"]

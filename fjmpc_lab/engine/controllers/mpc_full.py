"""MPC-full: MPC on the full joint model (21), giving the total motor torque directly.

State z = [q, q̇, θ, θ̇]. Decision (README "Model notes"): the three Table I weights
Q_y = [60, 2e-2, 5e-4] weigh the outputs y = [q, q̇, τ] with τ = K(θ − q), tracked to
[q_d, q̇_d, M q̈_d] (the joint torque that moves the link along the reference);
``full_outputs="dtheta"`` is the other reading, y = [q, q̇, θ̇] tracked to [q_d, q̇_d, q̇_d].
With ``preview`` (default) the QP sees the reference rows r_1..r_{N_P} over the horizon;
without, the current row r_0 held over it. The input is τ_m − g(q), gravity compensated
outside the model; its bounds keep τ_m within ±τ_max. This controller has no slow/fast
split: the whole command is reported as slow.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from fjmpc_lab.engine.controllers.arrays import Out
from fjmpc_lab.engine.controllers.base import ControlOutput, MPCStructure, RefRows
from fjmpc_lab.engine.controllers.mpc import MPCController
from fjmpc_lab.engine.controllers.mpc_arrays import QPArrays
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.plant import continuous_model, zoh


class MPCFullArrays(QPArrays["MPCFull"]):
    """``MPCFull.compute`` on arrays of runs (``fjmpc_lab.engine.controllers.arrays``)."""

    def step(self, y: tuple[np.ndarray, ...], r: np.ndarray, k: int, alive: np.ndarray) -> Out:
        t0 = time.perf_counter()
        g = self.g(y[0])
        U = self.unconstrained(np.stack(y[:4]), r, k)
        lo, hi = -self.tau_max - g, self.tau_max - g
        inside = (lo <= U.min(axis=0)) & (U.max(axis=0) <= hi)
        own = self.constrained(U, lo, hi, inside, alive)
        tau_m = U[0] + g
        out = [tau_m, tau_m.copy(), np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)]
        return self.finish(own, alive, time.perf_counter() - t0, y, r, out)


class MPCFull(MPCController):
    """MPC on the four-state flexible joint (21)."""

    name = "mpc-full"
    preset = {"Q_y": (60.0, 2e-2, 5e-4), "Q_u": (2e-6,)}
    uses = frozenset({"N_P", "N_C", "Q_y", "Q_u", "solver", "terminal_cost", "preview", "full_outputs"})
    mpc_structure = MPCStructure("full joint (21), z = [q, q̇, θ, θ̇]", states=4, order=2)
    color = "tab:purple"
    paper_table2 = (0.1364, 1.5461)
    array_law = MPCFullArrays

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        A, E = continuous_model(joint)
        Ad, Bd = zoh(A, E[:, :1], joint.Ts)
        K, M = joint.K, joint.M
        third = [-K, 0.0, K, 0.0] if gains.full_outputs == "tau" else [0.0, 0.0, 0.0, 1.0]  # τ or θ̇
        C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], third])
        # reference state: link on q_d, motor ahead by the deflection M q̈_d / K
        S = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, M / K], [0.0, 1.0, 0.0]])
        self.mpc = self.condensed(Ad, Bd, C, S)  # sets preview and first

    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        x = x[:4]  # the state part (q, q̇, θ, θ̇) of the measurement: MPC-full's model state
        mpc, tau_max = self.mpc, self.joint.tau_max
        g = self.joint.gravity(float(x[0]))
        f = mpc.linear_term(np.asarray(x, dtype=float), np.asarray(r)[self.first :].ravel())
        mpc.lb.fill(-tau_max - g)
        mpc.ub.fill(tau_max - g)
        U, seconds, status = mpc.solve(f, mpc.lb, mpc.ub)
        tau_m = float(U[0]) + g
        return ControlOutput(tau_m, tau_m, 0.0, seconds, status)

"""MPC-fast: MPC on the fast torque dynamics (19) under the link-side law (10).

The slow command τ_m,slow is the slow component (8) of the SP law with the gains' γ_rf
(1 in Table I: no shaping, so τ_m,slow = τ_d). The MPC state is z = [τ_fast, τ̇_fast] with
τ_fast = τ − τ_slow from (15). Decision (README "Model notes"): τ̇_fast = τ̇ − τ̇_slow, with
τ̇_slow from differentiating (10) and (14) along the measured motion, q̈ = (τ − g(q) − d_q q̇)/M
from (1) (τ_ext is unknown to the controller) and the reference's jerk by a difference over
one step. Eq. (16) drops τ̇_slow (it vanishes as ε → 0); at K = 362 N·m/rad it does not:
the link-side D_q feeds the vibration back and the loop is left with damping ratio 0.03.
The MPC regulates z to zero with input τ_m,fast; the bounds keep the total
τ_m,slow + τ_m,fast within ±τ_max at every step of N_C (τ_m,slow held over the horizon).
"""

from __future__ import annotations

import math

import numpy as np

from fjmpc_lab.controllers.base import ControlOutput, Controller
from fjmpc_lab.controllers.mpc import CondensedMPC
from fjmpc_lab.controllers.singular_perturbation import SPLaw
from fjmpc_lab.params import Gains, JointParams
from fjmpc_lab.plant import zoh


def fast_model(joint: JointParams) -> tuple[np.ndarray, np.ndarray]:
    """A_fast and E_fast of eq. (19)."""
    K, M, B = joint.K, joint.M, joint.B
    A = np.array([[0.0, 1.0], [-K * (1.0 / M + 1.0 / B), 0.0]])
    E = np.array([[0.0], [K / B]])
    return A, E


class MPCFast(Controller):
    """MPC on the torque vibration (19); the link-side PD (10) gives the slow part."""

    name = "mpc-fast"

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        self.law = SPLaw(joint, gains)
        Ad, Bd = zoh(*fast_model(joint), joint.Ts)
        self.mpc = CondensedMPC(
            Ad, Bd, np.eye(2), Q_y=gains.Q_y, Q_u=gains.Q_u, N_P=gains.N_P, N_C=gains.N_C,
            S=None, terminal=gains.terminal_cost, solver=gains.solver,
        )  # fmt: skip
        self._z = np.zeros(2)
        self.preview = 1  # one row ahead for the reference jerk

    def compute(self, x: np.ndarray, r: np.ndarray) -> ControlOutput:
        q, dq, th, dth = x.tolist()
        qd, dqd, ddqd = r[0].tolist()
        j = self.joint
        K, law, mpc = j.K, self.law, self.mpc
        tau, dtau = K * (th - q), K * (dth - dq)
        tau_d = law.tau_d(q, dq, qd, dqd, ddqd)
        tau_slow = law.tau_slow(tau_d, q)
        slow = law.gamma * tau_d - law.K_T * tau_slow
        # time derivatives of (10) and (14); g'(q) = mgl·cos q
        dg = j.mgl * math.cos(q) * dq if j.mgl else 0.0
        ddq = (tau - j.gravity(q) - j.d_q * dq) / j.M
        dddqd = (float(r[1, 2]) - ddqd) / j.Ts
        dtau_d = dg + law.inertia * dddqd - law.K_q * (dq - dqd) - law.D_q * (ddq - ddqd)
        z = self._z
        z[0] = tau - tau_slow
        z[1] = dtau - (j.M * dtau_d + law.B_d * dg) / law.inertia
        tau_max = self.joint.tau_max
        mpc.lb.fill(-tau_max - slow)
        mpc.ub.fill(tau_max - slow)
        U, seconds, status = mpc.solve(mpc.Fz @ z, mpc.lb, mpc.ub)
        fast = float(U[0])
        return ControlOutput(slow + fast, slow, fast, seconds, status)

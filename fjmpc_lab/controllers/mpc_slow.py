"""MPC-slow: MPC on the slow link dynamics (20) as outer loop, SP torque loop (3) inside.

The MPC state is z = [q, q̇], tracked to [q_d, q̇_d]; its input is the desired torque
τ_d − g(q) handed to the torque loop (3). Decision (README "Model notes"): the model's
inertia is the one the inner loop produces, M + B_d (``slow_inertia="shaped"``, default);
``"natural"`` uses M + B as printed in (20). Bounds: the first input is bounded so that
the torque loop's actual command γτ_d − K_Tτ − εK_Sτ̇ stays within ±τ_max; later inputs
by the quasi-steady motor torque (M + B)/(M + B_d)·(τ_d − g) + g.
"""

from __future__ import annotations

import numpy as np

from fjmpc_lab.controllers.base import ControlOutput, Controller
from fjmpc_lab.controllers.mpc import CondensedMPC
from fjmpc_lab.controllers.singular_perturbation import SPLaw
from fjmpc_lab.params import Gains, JointParams
from fjmpc_lab.plant import zoh


def slow_model(joint: JointParams, inertia: float) -> tuple[np.ndarray, np.ndarray]:
    """A_slow and E_slow of eq. (20) with the given inertia [kg·m²] and viscous friction."""
    d = joint.d_q + joint.d_theta
    A = np.array([[0.0, 1.0], [0.0, -d / inertia]])
    E = np.array([[0.0], [1.0 / inertia]])
    return A, E


class MPCSlow(Controller):
    """MPC on the rigid link model (20); the SP torque loop (3) realises its torque."""

    name = "mpc-slow"

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        self.law = law = SPLaw(joint, gains)
        inertia = law.inertia if gains.slow_inertia == "shaped" else joint.M + joint.B
        Ad, Bd = zoh(*slow_model(joint, inertia), joint.Ts)
        S = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        self.mpc = CondensedMPC(
            Ad, Bd, np.eye(2), Q_y=gains.Q_y, Q_u=gains.Q_u, N_P=gains.N_P, N_C=gains.N_C,
            S=S, terminal=gains.terminal_cost, solver=gains.solver,
        )  # fmt: skip
        self.preview = gains.N_P
        self._rho = (joint.M + joint.B) / law.inertia  # quasi-steady τ_m per unit τ_d
        self._z = np.zeros(2)

    def compute(self, x: np.ndarray, r: np.ndarray) -> ControlOutput:
        q, dq, th, dth = x.tolist()
        K, law, mpc, tau_max = self.joint.K, self.law, self.mpc, self.joint.tau_max
        tau, dtau = K * (th - q), K * (dth - dq)
        g = self.joint.gravity(q)
        z = self._z
        z[0] = q
        z[1] = dq
        f = mpc.linear_term(z, r[1:].ravel())
        inner = law.K_T * tau + law.eps_K_S * dtau  # what the torque loop adds to γτ_d
        mpc.lb.fill((-tau_max - g) / self._rho)
        mpc.ub.fill((tau_max - g) / self._rho)
        mpc.lb[0] = (-tau_max + inner) / law.gamma - g
        mpc.ub[0] = (tau_max + inner) / law.gamma - g
        U, seconds, status = mpc.solve(f, mpc.lb, mpc.ub)
        tau_d = float(U[0]) + g
        slow, fast = law.split(tau_d, q, tau, dtau)
        return ControlOutput(slow + fast, slow, fast, seconds, status)

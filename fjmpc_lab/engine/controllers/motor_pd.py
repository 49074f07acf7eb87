"""Motor-side PD, the baseline: τ_m = K_p(θ_d − θ) + D_p(q̇_d − θ̇) + g(q_d).

Gains from the rigid model (eq. 6): K_p = (M + B)·ω_n², D_p = 2ζω_n(M + B); the motor
target θ_d = q_d + g(q_d)/K includes the static deflection. Only motor-side signals are
fed back, so the joint's flexibility is ignored, as in the paper's baseline.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fjmpc_lab.engine.controllers.arrays import ArrayLaw, Out, rows, stack
from fjmpc_lab.engine.controllers.base import STATUS_OK, Controller, ControlOutput, RefRows
from fjmpc_lab.engine.params import Gains, JointParams


class MotorPDArrays(ArrayLaw["MotorPD"]):
    """``MotorPD.compute`` on arrays of runs (``fjmpc_lab.engine.controllers.arrays``)."""

    def __init__(self, ctrls: Sequence[MotorPD], R: np.ndarray | None = None) -> None:
        super().__init__(ctrls, R)
        self.K_p = stack([c.K_p for c in ctrls])
        self.D_p = stack([c.D_p for c in ctrls])

    def step(self, y: tuple[np.ndarray, ...], r: np.ndarray, k: int, alive: np.ndarray) -> Out:
        th, dth = y[2], y[3]
        qd, dqd, _ = rows(r, 0)
        g = self.g(qd + 0.0 * th)  # one value per run also for the batch's one reference
        tau_m = self.K_p * (qd + g / self.K - th) + self.D_p * (dqd - dth) + g
        z = np.zeros(self.n)
        return tau_m, tau_m, z, z, z


class MotorPD(Controller):
    """Classical motor-side PD with gravity compensation at the desired position."""

    name = "motor-pd"
    preset = {"omega_n": 14.0, "zeta": 0.7}
    uses = frozenset({"omega_n", "zeta"})
    color = "tab:gray"
    paper_table2 = (0.1945, 2.1071)
    array_law = MotorPDArrays

    @classmethod
    def impedance_inertia(cls, joint: JointParams, gains: Gains) -> float:
        """M + B [kg·m²]: K_p = (M + B)·ω_n², a motor-side stiffness in series with the joint's K."""
        return joint.M + joint.B

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        inertia = joint.M + joint.B
        self.K_p = inertia * gains.omega_n**2
        self.D_p = 2.0 * gains.zeta * gains.omega_n * inertia

    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        _, _, th, dth, _, _ = x  # the measurement (q, q̇, θ, θ̇, τ, τ̇): motor side only
        qd, dqd, _, _ = r[0]
        g = self.joint.gravity(qd)
        tau_m = self.K_p * (qd + g / self.joint.K - th) + self.D_p * (dqd - dth) + g
        return ControlOutput(tau_m, tau_m, 0.0, 0.0, STATUS_OK)

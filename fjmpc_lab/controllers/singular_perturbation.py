"""The classical SP controller: torque loop (3) under the link-side PD (10).

With K_T = γ_rf − 1 the torque loop shapes the apparent motor inertia to B_d = B/γ_rf,
and the slow closed loop is the rigid body (9): (M + B_d) q̈ + g(q) = τ_d. Decisions
(README "Model notes"): K_q = (M + B_d)·ω_n², D_q = 2ζω_n(M + B_d); ε·K_S is set so that
the torque loop, B K⁻¹ τ̈ + ε K_S τ̇ + (γ_rf + B/M) τ = γ_rf τ_d, has damping ratio ζ_f:
ε·K_S = 2ζ_f ω_f B / K with ω_f = √(K(γ_rf/B + 1/M)); τ and τ̇ are measured
(τ̇ = K(θ̇ − q̇)).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fjmpc_lab.controllers.base import STATUS_OK, Controller, ControlOutput, RefRows
from fjmpc_lab.params import Gains, JointParams


class SPLaw:
    """Gains and terms of eqs. (3), (8), (10) and (14) that SP, MPC-slow and MPC-fast share."""

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        self.joint = joint
        self.gamma = gains.gamma_rf
        self.K_T = gains.gamma_rf - 1.0
        self.B_d = joint.B / gains.gamma_rf  # shaped motor inertia [kg·m²]
        self.inertia = joint.M + self.B_d  # slow-model inertia of eq. (9) [kg·m²]
        self.K_q = self.inertia * gains.omega_n**2  # [N·m/rad]
        self.D_q = 2.0 * gains.zeta * gains.omega_n * self.inertia  # [N·m·s/rad]
        self.omega_f = math.sqrt(joint.K * (gains.gamma_rf / joint.B + 1.0 / joint.M))
        self.eps_K_S = 2.0 * gains.zeta_f * self.omega_f * joint.B / joint.K  # [s]

    def tau_d(self, q: float, dq: float, qd: float, dqd: float, ddqd: float) -> float:
        """Desired joint torque, eq. (10) [N·m]."""
        return self.joint.gravity(q) + self.inertia * ddqd - self.K_q * (q - qd) - self.D_q * (dq - dqd)

    def tau_slow(self, tau_d: float, q: float) -> float:
        """Quasi-steady joint torque under the torque loop, (14) with (8) [N·m].

        Solving τ_slow = (M τ_m,slow + B n)/(M + B) with τ_m,slow = γ τ_d − K_T τ_slow
        gives τ_slow = (M τ_d + B_d g(q))/(M + B_d).
        """
        return (self.joint.M * tau_d + self.B_d * self.joint.gravity(q)) / self.inertia

    def split(self, tau_d: float, q: float, tau: float, dtau: float) -> tuple[float, float]:
        """Slow and fast components of the torque loop (3), written as eq. (8) [N·m]."""
        ts = self.tau_slow(tau_d, q)
        slow = self.gamma * tau_d - self.K_T * ts
        fast = self.K_T * (ts - tau) - self.eps_K_S * dtau
        return slow, fast


class SingularPerturbation(Controller):
    """Classical SP control: eq. (3) with K_T = γ_rf − 1 under the link-side PD (10)."""

    name = "sp"
    preset = {"omega_n": 15.0, "zeta": 1.0, "gamma_rf": 2.0, "zeta_f": 1.0}
    uses = frozenset({"omega_n", "zeta", "gamma_rf", "zeta_f"})
    uses_sp_law = True
    color = "tab:red"
    paper_table2 = (0.0893, 1.4248)
    paper_note = "safety stop"

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        self.law = SPLaw(joint, gains)

    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        q, dq, th, dth = x
        qd, dqd, ddqd = r[0]
        K = self.joint.K
        tau_d = self.law.tau_d(q, dq, qd, dqd, ddqd)
        slow, fast = self.law.split(tau_d, q, K * (th - q), K * (dth - dq))
        return ControlOutput(slow + fast, slow, fast, 0.0, STATUS_OK)

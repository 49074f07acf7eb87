"""SP control per joint on the arm: the torque loop (3) under the link-side law (10).

Decision, how M(q) enters: the link-side law is (10) on the arm's slow model (9),
(M(q) + B_d)q̈ + C(q, q̇)q̇ + g(q) = τ_d, with the matrix in place of the joint's scalar:

    a_d = q̈_d − ω_n²(q − q_d) − 2ζω_n(q̇ − q̇_d),    τ_d = (M(q) + B_d) a_d + C(q, q̇)q̇ + g(q),

i.e. the joint's K_q = (M + B_d)ω_n², D_q = 2ζω_n(M + B_d) with M(q) itself. Why M(q) and not
its diagonal: then the slow closed loop is (M(q) + B_d)(ë + 2ζω_n ė + ω_n² e) = 0, every joint
at the single joint's ω_n and ζ in every configuration, where a diagonal-M PD leaves the
links coupled and its poles moving with q; and the quasi-steady torque (14) stays exact and
cheap: τ_slow = τ_d − B_d a_d = M(q)a_d + C q̇ + g (one RNEA), whose n = 1 case is
(M τ_d + B_d g)/(M + B_d). For n = 1 every term is the joint's (``SingularPerturbation``).

The torque loop (3), (8) is per joint with its own gains: K_T = γ_rf − 1, B_d,i = B_i/γ_rf,
ε·K_S,i = 2ζ_f ω_f,i B_i/K_i, ω_f,i = √(K_i(γ_rf/B_i + 1/M_i)) with M_i = M_ii(0), joint i's
link inertia at home (``fast_inertia``). The command is
not clipped here (the drive clips it to ±τ_max,i); MPC-fast and the MPCs bound theirs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fjmpc_lab.engine.arm_control.base import STATUS_OK, ArmController, ArmOutput, home_inertia
from fjmpc_lab.engine.arm_control.rigid import RigidBody
from fjmpc_lab.engine.params import Gains


def fast_inertia(arm: Any) -> np.ndarray:
    """M_i = M_ii(0) [kg·m²]: joint i's link inertia in its own fast model (19) and torque loop.

    Why the diagonal of M and not 1/(M⁻¹)_ii (the diagonal of (19)'s K(M⁻¹ + B⁻¹)): on arm-3 at
    q = 0 the coupled arm's slowest vibration is 4.75 Hz, the per-joint √(K_i(1/M_ii + 1/B_i))
    4.63 Hz, 1/(M⁻¹)_11 gives 7.5 Hz; and with 1/(M⁻¹)_ii arm-3's wrist QP, tuned for a far
    lighter link than it carries, does not settle on a 0.1 rad step under MPC-fast.
    """
    return np.diag(home_inertia(arm)).copy()


class ArmSPLaw:
    """The SP law (3), (8), (10), (14) on the arm, one ``Gains`` for every joint.

    Attributes (arrays over the joints where per joint):
        gamma, K_T: γ_rf and γ_rf − 1.
        B_d: shaped motor inertias B_i/γ_rf [kg·m²].
        M_fast: ``fast_inertia`` [kg·m²].
        omega_f: torque-loop natural frequencies [rad/s]; eps_K_S: ε·K_S,i [s].
    """

    def __init__(self, arm: Any, gains: Gains) -> None:
        self.body = RigidBody.of(arm)
        self.omega_n, self.zeta = gains.omega_n, gains.zeta
        K, B = np.asarray(arm.K, float), np.asarray(arm.B, float)
        self.gamma = gains.gamma_rf
        self.K_T = gains.gamma_rf - 1.0
        self.B_d = B / gains.gamma_rf
        self.M_fast = fast_inertia(arm)
        self.omega_f = np.sqrt(K * (gains.gamma_rf / B + 1.0 / self.M_fast))
        self.eps_K_S = 2.0 * gains.zeta_f * self.omega_f * B / K

    def acceleration(self, q: np.ndarray, dq: np.ndarray, r0: np.ndarray) -> np.ndarray:
        """The slow loop's commanded acceleration a_d [rad/s²] for the reference row r0 (4, n)."""
        w, z = self.omega_n, self.zeta
        return r0[2] - w * w * (q - r0[0]) - 2.0 * z * w * (dq - r0[1])

    def slow(self, q: np.ndarray, dq: np.ndarray, r0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """a_d [rad/s²], τ_d of (10) and τ_slow of (14) [N·m]."""
        a_d = self.acceleration(q, dq, r0)
        tau_slow = self.body.rnea(q, dq, a_d)  # M(q)a_d + C q̇ + g
        return a_d, tau_slow + self.B_d * a_d, tau_slow


class ArmSP(ArmController):
    """Classical SP control per joint: (3) with K_T = γ_rf − 1 under the arm's link-side law."""

    name = "sp"

    def __init__(self, arm: Any, gains: Gains) -> None:
        super().__init__(arm, gains)
        self.law = ArmSPLaw(arm, gains)

    def compute(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        q, dq, tau, dtau = y[0], y[1], y[4], y[5]
        law = self.law
        _, tau_d, tau_slow = law.slow(q, dq, r[0])
        slow = law.gamma * tau_d - law.K_T * tau_slow  # (8)
        fast = law.K_T * (tau_slow - tau) - law.eps_K_S * dtau
        return ArmOutput(slow + fast, slow, fast, 0.0, STATUS_OK)

"""The SP law, written once: torque loop (3) under the link-side PD (10), and the SP controller.

With K_T = γ_rf − 1 the torque loop shapes the apparent motor inertia to B_d = B/γ_rf,
and the slow closed loop is the rigid body (9): (M + B_d) q̈ + g(q) = τ_d. Decisions
(README "Model notes"): K_q = (M + B_d)·ω_n², D_q = 2ζω_n(M + B_d); ε·K_S is set so that
the torque loop, B K⁻¹ τ̈ + ε K_S τ̇ + (γ_rf + B/M) τ = γ_rf τ_d, has damping ratio ζ_f:
ε·K_S = 2ζ_f ω_f B / K with ω_f = √(K(γ_rf/B + 1/M)); τ and τ̇ are measured
(τ̇ = K(θ̇ − q̇)).

The law's gains and terms are plain functions of their arguments that work on floats and
on numpy arrays alike: the controllers (SP, MPC-slow, MPC-fast) call them on floats, the
Fig. 5 validity map on arrays of thousands of joints at once, and the eigen analysis on
unit states to read off the law's linear feedback row, the batches (``SPArrays``) on one
value per run. ``SPLaw`` binds them to one joint and one set of gains.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple, TypeVar

import numpy as np

from fjmpc_lab.engine.controllers.arrays import ArrayLaw, Out, rows, stack
from fjmpc_lab.engine.controllers.base import STATUS_OK, Controller, ControlOutput, RefRows
from fjmpc_lab.engine.params import Gains, JointParams

#: a float, or a numpy array of them (every function here broadcasts)
F = TypeVar("F", float, np.ndarray)


class SPGains(NamedTuple):
    """Gains of the SP law (3), (10): each a float, or an array for a batch of joints."""

    gamma: Any  # γ_rf, the factor of τ_d in (3)
    K_T: Any  # torque-loop gain γ_rf − 1
    B_d: Any  # shaped motor inertia B/γ_rf [kg·m²]
    inertia: Any  # slow-model inertia M + B_d of eq. (9) [kg·m²]
    K_q: Any  # link-side stiffness (M + B_d)·ω_n² [N·m/rad]
    D_q: Any  # link-side damping 2ζω_n(M + B_d) [N·m·s/rad]
    omega_f: Any  # torque-loop natural frequency √(K(γ_rf/B + 1/M)) [rad/s]
    eps_K_S: Any  # ε·K_S = 2ζ_f ω_f B/K [s]


def _sqrt(x: F) -> F:
    return math.sqrt(x) if isinstance(x, float) else np.sqrt(x)


def sp_gains(M: float, B: float, K: F, gamma_rf: F, omega_n: F, zeta: float, zeta_f: float) -> SPGains:
    """Gains of the SP law for link inertia M, motor inertia B [kg·m²] and stiffness K [N·m/rad]."""
    B_d = B / gamma_rf
    inertia = M + B_d
    omega_f = _sqrt(K * (gamma_rf / B + 1.0 / M))
    return SPGains(
        gamma=gamma_rf,
        K_T=gamma_rf - 1.0,
        B_d=B_d,
        inertia=inertia,
        K_q=inertia * omega_n**2,
        D_q=2.0 * zeta * omega_n * inertia,
        omega_f=omega_f,
        eps_K_S=2.0 * zeta_f * omega_f * B / K,
    )


def link_inertia(joint: JointParams, gains: Gains) -> float:
    """The slow model's inertia M + B_d of (9) [kg·m²], B_d = B/γ_rf: K_q = (M + B_d)·ω_n²."""
    return joint.M + joint.B / gains.gamma_rf


def desired_torque(g: F, q: F, dq: F, q_d: F, dq_d: F, ddq_d: F, inertia: F, K_q: F, D_q: F) -> F:
    """Desired joint torque τ_d of the link-side PD (10) [N·m].

    τ_d = g(q) + (M + B_d) q̈_d − K_q (q − q_d) − D_q (q̇ − q̇_d). It is linear in its
    signals, so with their time derivatives (ġ, q̇, q̈, q̈_d, q⃛_d) it gives τ̇_d.
    """
    return g + inertia * ddq_d - K_q * (q - q_d) - D_q * (dq - dq_d)


def quasi_steady_torque(tau_d: F, g: F, M: float, B_d: F, inertia: F) -> F:
    """Quasi-steady joint torque τ_slow under the torque loop, (14) with (8) [N·m].

    Solving τ_slow = (M τ_m,slow + B n)/(M + B) with τ_m,slow = γ τ_d − K_T τ_slow gives
    τ_slow = (M τ_d + B_d g(q))/(M + B_d). Linear too: with (τ̇_d, ġ) it gives τ̇_slow.
    """
    return (M * tau_d + B_d * g) / inertia


def torque_loop(tau_d: F, tau_slow: F, tau: F, dtau: F, gamma: F, K_T: F, eps_K_S: F) -> tuple[F, F]:
    """Slow and fast components of the torque loop (3), written as eq. (8) [N·m].

    τ_m,slow = γ τ_d − K_T τ_slow, τ_m,fast = K_T (τ_slow − τ) − εK_S τ̇; their sum is
    (3): τ_m = γ τ_d − K_T τ − εK_S τ̇.
    """
    return gamma * tau_d - K_T * tau_slow, K_T * (tau_slow - tau) - eps_K_S * dtau


class SPLaw:
    """The SP law (3), (8), (10), (14) for one joint and one set of gains (floats).

    Attributes:
        joint: the joint it is designed for.
        gamma, K_T, B_d, inertia, K_q, D_q, omega_f, eps_K_S: its gains (``SPGains``).
    """

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        self.joint = joint
        g = sp_gains(joint.M, joint.B, joint.K, gains.gamma_rf, gains.omega_n, gains.zeta, gains.zeta_f)
        self.gamma: float = g.gamma
        self.K_T: float = g.K_T
        self.B_d: float = g.B_d  # [kg·m²]
        self.inertia: float = g.inertia  # [kg·m²]
        self.K_q: float = g.K_q  # [N·m/rad]
        self.D_q: float = g.D_q  # [N·m·s/rad]
        self.omega_f: float = g.omega_f  # [rad/s]
        self.eps_K_S: float = g.eps_K_S  # [s]

    def tau_d(self, q: float, dq: float, qd: float, dqd: float, ddqd: float) -> float:
        """Desired joint torque, eq. (10) [N·m]."""
        return desired_torque(self.joint.gravity(q), q, dq, qd, dqd, ddqd, self.inertia, self.K_q, self.D_q)

    def tau_slow(self, tau_d: float, q: float) -> float:
        """Quasi-steady joint torque under the torque loop, (14) with (8) [N·m]."""
        return quasi_steady_torque(tau_d, self.joint.gravity(q), self.joint.M, self.B_d, self.inertia)

    def split(self, tau_d: float, q: float, tau: float, dtau: float) -> tuple[float, float]:
        """Slow and fast components of the torque loop (3), written as eq. (8) [N·m]."""
        return torque_loop(tau_d, self.tau_slow(tau_d, q), tau, dtau, self.gamma, self.K_T, self.eps_K_S)


def stacked_gains(laws: Sequence[SPLaw]) -> SPGains:
    """The gains of ``laws``, one array entry per law (for the array laws of the SP-law users)."""
    return SPGains(*(stack([getattr(law, field) for law in laws]) for field in SPGains._fields))


class SPArrays(ArrayLaw["SingularPerturbation"]):
    """``SingularPerturbation.compute`` on arrays of runs (``fjmpc_lab.engine.controllers.arrays``)."""

    def __init__(self, ctrls: Sequence[SingularPerturbation], R: np.ndarray | None = None) -> None:
        super().__init__(ctrls, R)
        self.sp = stacked_gains([c.law for c in ctrls])

    def step(self, y: tuple[np.ndarray, ...], r: np.ndarray, k: int, alive: np.ndarray) -> Out:
        q, dq, _, _, tau, dtau = y
        qd, dqd, ddqd = rows(r, 0)
        sp, g = self.sp, self.g(q)
        tau_d = desired_torque(g, q, dq, qd, dqd, ddqd, sp.inertia, sp.K_q, sp.D_q)  # (10)
        tau_slow = quasi_steady_torque(tau_d, g, self.M, sp.B_d, sp.inertia)  # (14)
        slow, fast = torque_loop(tau_d, tau_slow, tau, dtau, sp.gamma, sp.K_T, sp.eps_K_S)
        z = np.zeros(self.n)
        return slow + fast, slow, fast, z, z


class SingularPerturbation(Controller):
    """Classical SP control: eq. (3) with K_T = γ_rf − 1 under the link-side PD (10)."""

    name = "sp"
    preset = {"omega_n": 15.0, "zeta": 1.0, "gamma_rf": 2.0, "zeta_f": 1.0}
    uses = frozenset({"omega_n", "zeta", "gamma_rf", "zeta_f"})
    uses_sp_law = True
    color = "tab:red"
    paper_table2 = (0.0893, 1.4248)
    paper_note = "safety stop"
    array_law = SPArrays

    @classmethod
    def impedance_inertia(cls, joint: JointParams, gains: Gains) -> float:
        """M + B_d [kg·m²] (B_d = B/γ_rf): K_q = (M + B_d)·ω_n² of (10)."""
        return link_inertia(joint, gains)

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        self.law = SPLaw(joint, gains)

    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        q, dq, _, _, tau, dtau = x  # the measurement; τ, τ̇ from the torque sensor
        qd, dqd, ddqd, _ = r[0]
        law, joint = self.law, self.joint
        g = joint.gravity(q)
        tau_d = desired_torque(g, q, dq, qd, dqd, ddqd, law.inertia, law.K_q, law.D_q)  # (10)
        tau_slow = quasi_steady_torque(tau_d, g, joint.M, law.B_d, law.inertia)  # (14)
        slow, fast = torque_loop(tau_d, tau_slow, tau, dtau, law.gamma, law.K_T, law.eps_K_S)
        return ControlOutput(slow + fast, slow, fast, 0.0, STATUS_OK)

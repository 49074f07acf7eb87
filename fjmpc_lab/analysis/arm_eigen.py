"""Time-scale separation on the arm: the fast and slow eigenvalues of the linearised closed loop
at the current configuration, against the ideal subsystems (the single joint's
``fjmpc_lab.analysis.eigen`` for n joints).

The arm is linearised about its static equilibrium at q0 (reference q_d = q0 held, the motors
ahead by the spring's deflection K⁻¹g(q0)): δq̈ = M(q0)⁻¹(K(δθ − δq) − G δq), G = ∂g/∂q(q0),
δθ̈ = B⁻¹(δτ_m − K(δθ − δq) − D_θ δθ̇) (``mpc_full.full_model``), a 4n-state system.

* ``sp_separation`` (the SP validity measure): under the arm's SP law (``arm_control.sp``) the
  feedback is, analytically, δτ_m = F δx with
  F = [γ(G − ω_n²(M + B_d)) + K_T K,  −2γζω_n(M + B_d) + εK_S K,  −K_T K,  −εK_S K]
  (τ_m = γτ_d − K_Tτ − εK_Sτ̇; the Coriolis term is quadratic in q̇ and drops out). Ideal slow
  subsystem (9) under (10): n copies of s² + 2ζω_n s + ω_n² (the law makes it every joint's,
  in every configuration). Ideal fast subsystem, the boundary layer of the torque loop with
  q̈ = M⁻¹τ: τ̈ + KB⁻¹εK_S τ̇ + K(γB⁻¹ + M(q0)⁻¹)τ = 0, 2n eigenvalues, coupled through M(q0)⁻¹.
* ``controller_separation``: any arm controller, its feedback by central differences of its own
  ``compute`` at the equilibrium (exact for a law linear there: SP, and an MPC whose bounds are
  inactive), closed around the ZOH of the linearised arm; z ↦ s = ln(z)/Ts. Ideal subsystems
  as the joint's: MPC-fast's fast ones are its n QPs' own loops on their models (19), MPC-slow's
  slow ones its QP's loop on its model (20).

The 4n closed-loop eigenvalues are split by magnitude, the 2n smallest slow; ``ratio`` =
min|fast| / max|slow|, and ``separated`` uses the joint's thresholds (``RATIO_MIN``,
``ZETA_MIN``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fjmpc_lab.analysis.eigen import RATIO_MIN, ZETA_MIN, second_order_roots
from fjmpc_lab.engine.arm_control.base import ArmController
from fjmpc_lab.engine.arm_control.mpc_fast import ArmMPCFast
from fjmpc_lab.engine.arm_control.mpc_full import full_model
from fjmpc_lab.engine.arm_control.mpc_slow import ArmMPCSlow
from fjmpc_lab.engine.arm_control.registry import ARM_CONTROLLERS, arm_controller
from fjmpc_lab.engine.arm_control.rigid import RigidBody
from fjmpc_lab.engine.arm_control.sp import ArmSPLaw
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.engine.plant import zoh
from fjmpc_lab.errors import ParameterError


@dataclass(frozen=True)
class ArmSeparation:
    """Eigenvalues [1/s] of the arm's linearised closed loop at q0 and of its ideal subsystems.

    Attributes:
        q0: the configuration [rad].
        closed_loop: the 4n closed-loop eigenvalues, by magnitude (the 2n slow first).
        slow, fast: the ideal slow and fast subsystems' eigenvalues (2n each).
        wn, zeta: natural frequency [rad/s] and damping ratio of each closed-loop eigenvalue.
        ratio: min|closed-loop fast| / max|closed-loop slow|.
        stable, separated, warning: as the single joint's ``Separation``.
    """

    q0: np.ndarray
    closed_loop: np.ndarray
    slow: np.ndarray
    fast: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray
    ratio: float
    stable: bool
    separated: bool
    warning: str | None

    @property
    def closed_loop_slow(self) -> np.ndarray:
        """The 2n closed-loop eigenvalues of smallest magnitude [1/s]."""
        return self.closed_loop[: len(self.closed_loop) // 2]

    @property
    def closed_loop_fast(self) -> np.ndarray:
        """The 2n closed-loop eigenvalues of largest magnitude [1/s]."""
        return self.closed_loop[len(self.closed_loop) // 2 :]


def equilibrium(arm: Any, q0: np.ndarray) -> np.ndarray:
    """The static state at q0: x* = (q0, 0, q0 + K⁻¹g(q0), 0)."""
    q0 = np.asarray(q0, float)
    z = np.zeros(arm.n)
    return np.concatenate([q0, z, q0 + np.asarray(arm.gravity(q0), float) / np.asarray(arm.K, float), z])


def measure(arm: Any, x: np.ndarray) -> np.ndarray:
    """The ideal measurement y (6, n) of the state x: q, q̇, θ, θ̇, τ = K(θ − q), τ̇ = K(θ̇ − q̇)."""
    q, dq, th, dth = np.asarray(x, float).reshape(4, arm.n)
    K = np.asarray(arm.K, float)
    return np.vstack([q, dq, th, dth, K * (th - q), K * (dth - dq)])


def hold_reference(ctrl: ArmController, q0: np.ndarray) -> np.ndarray:
    """The reference window of q_d = q0 held, (preview + 1, 4, n)."""
    r = np.zeros((ctrl.preview + 1, 4, ctrl.n))
    r[:, 0] = q0
    return r


def sp_feedback(arm: Any, gains: Gains, q0: np.ndarray) -> np.ndarray:
    """F (n × 4n) with δτ_m = F δx for the arm's SP law at its equilibrium at q0 (module doc)."""
    law = ArmSPLaw(arm, gains)
    q0 = np.asarray(q0, float)
    M = np.asarray(arm.mass_matrix(q0), float)
    G = RigidBody.of(arm).gravity_jacobian(q0)
    K, J = np.diag(np.asarray(arm.K, float)), M + np.diag(law.B_d)
    w, z, gam, eKS = gains.omega_n, gains.zeta, law.gamma, np.diag(law.eps_K_S)
    return np.hstack([gam * (G - w * w * J) + law.K_T * K, -2.0 * gam * z * w * J + eKS @ K, -law.K_T * K, -eKS @ K])


def sp_closed_loop(arm: Any, gains: Gains, q0: np.ndarray) -> np.ndarray:
    """Continuous closed-loop matrix A + E F of the SP-controlled arm at q0 [1/s], 4n × 4n."""
    A, E, _ = full_model(arm, RigidBody.of(arm), np.asarray(q0, float))
    return A + E @ sp_feedback(arm, gains, q0)


def torque_loop_roots(arm: Any, law: ArmSPLaw, q0: np.ndarray) -> np.ndarray:
    """The ideal fast subsystem of the torque loop at q0 (module doc), 2n eigenvalues [1/s]."""
    n = arm.n
    K, iB = np.diag(np.asarray(arm.K, float)), np.diag(1.0 / np.asarray(arm.B, float))
    iM = np.linalg.inv(np.asarray(arm.mass_matrix(np.asarray(q0, float)), float))
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-K @ (law.gamma * iB + iM), -K @ iB @ np.diag(law.eps_K_S)]])
    return np.linalg.eigvals(A)


def _separation(q0: np.ndarray, poles: np.ndarray, slow: np.ndarray, fast: np.ndarray) -> ArmSeparation:
    poles = poles[np.lexsort((poles.imag, np.abs(poles)))]
    half = len(poles) // 2
    wn = np.abs(poles)
    zeta = np.where(wn > 0, -poles.real / np.where(wn > 0, wn, 1.0), -1.0)
    ratio = float(np.min(wn[half:]) / max(float(np.max(wn[:half])), 1e-300))
    worst = poles[int(np.argmax(poles.real))]
    warning: str | None = None
    if worst.real >= 0.0:
        warning = f"closed loop unstable: eigenvalue {worst.real:.3g}{worst.imag:+.3g}j 1/s in the right half-plane"
    elif ratio < RATIO_MIN:
        warning = (
            f"time scales not separated: ratio {ratio:.2f} < {RATIO_MIN:g}; "
            f"|λ_fast|min = {wn[half]:.3g} vs |λ_slow|max = {wn[half - 1]:.3g} 1/s"
        )
    elif float(np.min(zeta)) < ZETA_MIN:
        i = int(np.argmin(zeta))
        warning = f"mode at {wn[i]:.3g} rad/s barely damped: ζ = {zeta[i]:.3f} < {ZETA_MIN:g}"
    return ArmSeparation(
        q0=np.asarray(q0, float),
        closed_loop=poles,
        slow=np.sort_complex(slow),
        fast=np.sort_complex(fast),
        wn=wn,
        zeta=zeta,
        ratio=ratio,
        stable=bool(worst.real < 0.0),
        separated=warning is None,
        warning=warning,
    )


def sp_separation(arm: Any, gains: Gains, q0: np.ndarray | None = None) -> ArmSeparation:
    """The SP validity measure on the arm at q0 (home if None): the analytic linearisation."""
    q0 = np.zeros(arm.n) if q0 is None else np.asarray(q0, float)
    poles = np.linalg.eigvals(sp_closed_loop(arm, gains, q0))
    slow = np.tile(second_order_roots(gains.omega_n, gains.zeta), arm.n)
    return _separation(q0, poles, slow, torque_loop_roots(arm, ArmSPLaw(arm, gains), q0))


def controller_feedback(arm: Any, ctrl: ArmController, q0: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """F (n × 4n) with δτ_m ≈ F δx of ``ctrl`` at the equilibrium at q0, by central differences
    of its own ``compute`` (an MPC's model is first put about q0 by one call there)."""
    x0, r = equilibrium(arm, q0), hold_reference(ctrl, q0)
    ctrl.compute(measure(arm, x0), r)
    F = np.empty((arm.n, 4 * arm.n))
    for i in range(4 * arm.n):
        e = np.zeros(4 * arm.n)
        e[i] = h
        up = ctrl.compute(measure(arm, x0 + e), r).tau_m
        down = ctrl.compute(measure(arm, x0 - e), r).tau_m
        F[:, i] = (up - down) / (2.0 * h)
    return F


def _to_s(z: np.ndarray, Ts: float) -> np.ndarray:
    return np.log(np.asarray(z, complex)) / Ts


def controller_separation(
    arm: Any, name: str, gains: Gains | None = None, q0: np.ndarray | None = None
) -> ArmSeparation:
    """The separation of arm controller ``name`` at q0 (home if None): its discrete closed loop on
    the ZOH of the linearised arm, in s = ln(z)/Ts, against its ideal subsystems (module doc)."""
    q0 = np.zeros(arm.n) if q0 is None else np.asarray(q0, float)
    ctrl = arm_controller(name, arm, gains)
    K_O = ctrl.gains.K_O if ctrl.name == "mpc-fast" else 0.0
    if K_O > 0.0:  # (central differences of its compute would move the observer's state)
        raise ParameterError("K_O", "0 for the arm's eigenvalues (its τ_ext observer is not linearised)", K_O)
    Ts = float(arm.params.Ts)
    A, E, _ = full_model(arm, RigidBody.of(arm), q0)
    Ad, Bd = zoh(A, E, Ts)
    poles = _to_s(np.linalg.eigvals(Ad + Bd @ controller_feedback(arm, ctrl, q0)), Ts)
    g = ctrl.gains
    slow = np.tile(second_order_roots(g.omega_n, g.zeta), arm.n)
    fast = torque_loop_roots(arm, ArmSPLaw(arm, g), q0)
    if isinstance(ctrl, ArmMPCFast):  # each joint's QP on its own model (19)
        from fjmpc_lab.engine.controllers.mpc_fast import fast_model

        loops = []
        for c in ctrl.joints:
            Afd, Bfd = zoh(*fast_model(c.joint), Ts)
            loops.append(np.linalg.eigvals(Afd + Bfd @ -(c.mpc.H_inv @ c.mpc.Fz)[:1]))
        fast = _to_s(np.concatenate(loops), Ts)
    elif isinstance(ctrl, ArmMPCSlow):  # its QP's loop on its model (20) about q0
        mpc = ctrl.model_at(q0)
        n = arm.n
        Phi1, Gam1 = mpc.Phi[: 2 * n], mpc.Gamma[: 2 * n]  # one step: A_d, and B_d in U's first block
        slow = _to_s(np.linalg.eigvals(Phi1 + Gam1[:, :n] @ -(mpc.H_inv @ mpc.Fz)[:n]), Ts)
    return _separation(q0, poles, slow, fast)


def separation_of(name: str) -> Any:
    """The arm's separation analysis of controller ``name``, as the joint's ``separation_of``:
    ``sp_separation`` (analytic) for SP, ``controller_separation`` for MPC-fast and MPC-slow (their
    own loops), None for motor-PD and MPC-full, which have no two time scales of the SP law.
    Each is called as ``f(arm, gains, q0)``."""
    if name == "sp":
        return sp_separation
    if name in ("mpc-fast", "mpc-slow"):
        return lambda arm, gains=None, q0=None: controller_separation(arm, name, gains, q0)
    if name in ARM_CONTROLLERS:
        return None
    raise ParameterError("controller", "one of " + ", ".join(ARM_CONTROLLERS), name)


__all__ = [
    "ArmSeparation",
    "controller_feedback",
    "controller_separation",
    "equilibrium",
    "measure",
    "separation_of",
    "sp_closed_loop",
    "sp_feedback",
    "sp_separation",
    "torque_loop_roots",
]

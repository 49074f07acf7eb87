"""The links' rigid-body terms the arm's controllers need beyond ``Arm``'s own methods.

The SP law on the arm writes the quasi-steady joint torque as inverse dynamics,
τ_slow = M(q) a + C(q, q̇)q̇ + g(q) (``rnea``), and MPC-fast subtracts its rate along the measured
motion (``rnea_rate``); both come from Pinocchio (analytic RNEA derivatives) on the arm's own
URDF (``arm.params.urdf``), so any object with ``Arm``'s attributes will do; an arm that has
its own compiled terms (``rigid_body()``, as ``engine.arm_fast.FastArm``) gives those instead
(``RigidBody.of``), with the same methods (``RigidTerms``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np


class RigidTerms(Protocol):
    """What the controllers call: ``RigidBody``'s methods (or a compiled twin's)."""

    def rnea(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray: ...

    def rnea_rate(
        self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, a: np.ndarray, da: np.ndarray
    ) -> np.ndarray: ...

    def forward(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray: ...

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray: ...


class RigidBody:
    """Pinocchio's model of the links of ``urdf`` (read once) and its dynamics [SI]."""

    def __init__(self, urdf: str | Path) -> None:
        import pinocchio as pin  # (here: the single joint never needs it)

        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.n = int(self.model.nv)
        self._upper = np.triu(np.ones((self.n, self.n), dtype=bool))  # where Pinocchio writes M

    @staticmethod
    def of(arm: Any) -> RigidTerms:
        """The rigid-body terms of ``arm``: its own ``rigid_body()`` if it has one (a compiled
        twin, one instance per caller), else Pinocchio on its ``params.urdf``."""
        own = getattr(arm, "rigid_body", None)
        if callable(own):
            terms: RigidTerms = own()
            return terms
        return RigidBody(arm.params.urdf)

    def rnea(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Inverse dynamics M(q)q̈ + C(q, q̇)q̇ + g(q) [N·m]."""
        return np.array(self._pin.rnea(self.model, self.data, q, dq, ddq))

    def rnea_rate(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, a: np.ndarray, da: np.ndarray) -> np.ndarray:
        """d/dt of ``rnea(q, q̇, a)`` along a motion with acceleration q̈ while a changes at ȧ
        [N·m/s]: ∂/∂q·q̇ + ∂/∂q̇·q̈ + M(q)·ȧ."""
        d_q, d_v, M = self._pin.computeRNEADerivatives(self.model, self.data, q, dq, a)
        M = np.where(self._upper, M, M.T)  # Pinocchio fills the upper triangle
        return np.asarray(d_q @ dq + d_v @ ddq + M @ da)

    def forward(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The links' acceleration q̈ = M(q)⁻¹(τ − C q̇ − g) under the joint torques τ [rad/s²]."""
        return np.array(self._pin.aba(self.model, self.data, q, dq, tau))

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂g/∂q [N·m/rad], n × n."""
        return np.array(self._pin.computeGeneralizedGravityDerivatives(self.model, self.data, q))

    def momentum_terms(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M(q) [kg·m²] and C(q, q̇)ᵀq̇ − g(q) [N·m], with Ṁ = C + Cᵀ (Pinocchio's C): the link
        momentum p = M q̇ then obeys ṗ = τ + τ_ext + Cᵀq̇ − g (a momentum observer's terms)."""
        pin, model, data = self._pin, self.model, self.data
        M = np.array(pin.crba(model, data, q))
        M = np.where(self._upper, M, M.T)  # Pinocchio fills the upper triangle
        C = np.array(pin.computeCoriolisMatrix(model, data, q, dq))
        g = np.array(pin.computeGeneralizedGravity(model, data, q))
        return M, C.T @ dq - g

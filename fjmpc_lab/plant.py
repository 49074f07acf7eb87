"""The flexible joint, eqs. (1)-(2), stepped over one control period.

State x = [q, q̇, θ, θ̇] (link and motor position [rad] and velocity [rad/s]); inputs
u = [τ_m, τ_ext] [N·m], held over Ts (zero-order hold). Without gravity the joint is
linear and one step is the exact discretisation x⁺ = A_d x + B_d u (matrix exponential).
With gravity (mgl > 0) a fixed-step RK4 with ``substeps`` sub-steps integrates it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm

from fjmpc_lab.params import JointParams


def continuous_model(p: JointParams) -> tuple[np.ndarray, np.ndarray]:
    """Linear part of eqs. (1)-(2): ẋ = A x + E u, u = [τ_m, τ_ext], gravity excluded."""
    M, B, K = p.M, p.B, p.K
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-K / M, -p.d_q / M, K / M, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [K / B, 0.0, -K / B, -p.d_theta / B],
        ]
    )
    E = np.array([[0.0, 0.0], [0.0, 1.0 / M], [0.0, 0.0], [1.0 / B, 0.0]])
    return A, E


def zoh(A: np.ndarray, E: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ẋ = A x + E u over Ts [s]."""
    n, m = E.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = E
    phi = expm(aug * Ts)
    return phi[:n, :n], phi[:n, n:]


class Plant:
    """One flexible joint with its drive; ``step`` advances the state by Ts."""

    def __init__(self, params: JointParams, substeps: int = 10) -> None:
        self.params = params
        self.A, self.E = continuous_model(params)
        self.Ad, self.Bd = zoh(self.A, self.E, params.Ts)
        self.substeps = substeps
        # [A_d | B_d] as 24 floats, row by row: for 4 states plain float arithmetic on
        # locals beats a numpy call (0.9 µs against 1.6 µs a step here)
        self._flat = tuple(np.hstack([self.Ad, self.Bd]).ravel().tolist())

    def step(self, x: Sequence[float], tau_m: float, tau_ext: float = 0.0) -> tuple[float, ...]:
        """State after one period with τ_m and τ_ext [N·m] held, as a tuple (q, q̇, θ, θ̇)."""
        if self.params.mgl:
            return tuple(self._rk4(np.asarray(x, dtype=float), tau_m, tau_ext).tolist())
        q, dq, th, dth = x
        u, w = tau_m, tau_ext
        a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, c0, c1, c2, c3, c4, c5, d0, d1, d2, d3, d4, d5 = self._flat
        return (
            a0 * q + a1 * dq + a2 * th + a3 * dth + a4 * u + a5 * w,
            b0 * q + b1 * dq + b2 * th + b3 * dth + b4 * u + b5 * w,
            c0 * q + c1 * dq + c2 * th + c3 * dth + c4 * u + c5 * w,
            d0 * q + d1 * dq + d2 * th + d3 * dth + d4 * u + d5 * w,
        )

    def _rk4(self, x: np.ndarray, tau_m: float, tau_ext: float) -> np.ndarray:
        A, E, mgl = self.A, self.E, self.params.mgl
        u = np.array([tau_m, tau_ext])
        g = np.array([0.0, -mgl / self.params.M, 0.0, 0.0])

        def f(s: np.ndarray) -> np.ndarray:
            return A @ s + E @ u + g * np.sin(s[0])

        h = self.params.Ts / self.substeps
        for _ in range(self.substeps):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def energy(self, x: np.ndarray) -> np.ndarray:
        """Total mechanical energy [J] of a state (or of rows of states)."""
        p = self.params
        x = np.asarray(x)
        q, dq, th, dth = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        return 0.5 * p.M * dq**2 + 0.5 * p.B * dth**2 + 0.5 * p.K * (th - q) ** 2 + p.mgl * (1.0 - np.cos(q))

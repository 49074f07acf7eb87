"""MPC-full on the arm: one QP on the coupled 4n-state linearisation, n·N_C variables.

Linearisation (``LinearisedMPC``: about the measured configuration q*, rebuilt as q moves): the
static equilibrium z* = (q*, 0, q* + K⁻¹g(q*), 0) with τ_m* = g(q*), and about it

    δq̈ = M(q*)⁻¹(K(δθ − δq) − G(q*)δq),    δθ̈ = B⁻¹(δτ_m − K(δθ − δq) − D_θ δθ̇),   G = ∂g/∂q;

C(q, q̇)q̇ is quadratic in q̇ and drops out at q̇ = 0. M(q*)⁻¹ couples the joints, so the QP is
one of n·N_C inputs. Outputs y = [q, q̇, τ] per joint (``full_outputs="dtheta"``: θ̇ for τ),
weighted by the joint's Q_y. The input is δτ_m = τ_m − g(q*), its bounds keep every τ_m,i
within ±τ_max,i. No slow/fast split: the command is reported as slow.

The reference state of a row (``full_ref``, as the joint's):
- ``"consistent"`` (default): eq. (1) along q_d, exact. The links on q_d ask the springs for the
  inverse dynamics τ_ref = M(q_d)q̈_d + C(q_d, q̇_d)q̇_d + g(q_d), so θ_ref = q_d + K⁻¹τ_ref and
  θ̇_ref = q̇_d + K⁻¹τ̇_ref, τ̇_ref its rate along q_d (``RigidBody.rnea_rate`` with the jerk
  q⃛_d). Nonlinear in the row, so each row's state is computed (``reference_states``) and the
  QP reads the states (S = I); a row stays valid as the window slides, so a period computes one.
- ``"quasistatic"``: the joint's old form, linearised about q*: θ_ref = q_d + K⁻¹(g(q*) +
  G(q*)(q_d − q*) + M(q*)q̈_d), θ̇_ref = q̇_d. It drops C q̇_d and (M/K)q⃛_d, which outgrows q̇_d
  past the joint's √(K/M)/2π.
For n = 1 without gravity either form is the single joint's MPC-full (21) with that ``full_ref``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fjmpc_lab.engine.arm_control.base import ArmOutput
from fjmpc_lab.engine.arm_control.condensed import MultiInputMPC
from fjmpc_lab.engine.arm_control.linearised import LinearisedMPC
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.engine.plant import zoh


def full_model(arm: Any, body: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (4n × 4n) and E (4n × n) of the arm linearised about its equilibrium at q, and M(q)."""
    n = arm.n
    M = np.asarray(arm.mass_matrix(q), float)
    G = body.gravity_jacobian(q)
    K, iB = np.diag(np.asarray(arm.K, float)), np.diag(1.0 / np.asarray(arm.B, float))
    iM = np.linalg.inv(M)
    D = np.diag(np.asarray(arm.d_theta, float))
    A = np.zeros((4 * n, 4 * n))
    s_q, s_dq, s_th, s_dth = (slice(i * n, (i + 1) * n) for i in range(4))  # the blocks of x
    A[s_q, s_dq] = A[s_th, s_dth] = np.eye(n)
    A[s_dq, s_q], A[s_dq, s_th] = -iM @ (K + G), iM @ K
    A[s_dth, s_q], A[s_dth, s_th], A[s_dth, s_dth] = iB @ K, -iB @ K, -iB @ D
    E = np.zeros((4 * n, n))
    E[s_dth] = iB
    return A, E, M


class ArmMPCFull(LinearisedMPC):
    """MPC on the coupled flexible arm, linearised about the current configuration."""

    name = "mpc-full"

    def __init__(self, arm: Any, gains: Gains) -> None:
        self.tau_out = gains.full_outputs == "tau"
        self.consistent = gains.full_ref == "consistent"
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # the last window's rows and their states
        super().__init__(arm, gains)

    def build(self, q: np.ndarray) -> MultiInputMPC:
        n = self.n
        A, E, M = full_model(self.arm, self.body, q)
        Ad, Bd = zoh(A, E, self.Ts)
        eye, K = np.eye(n), np.diag(self.K)
        b = [slice(i * n, (i + 1) * n) for i in range(4)]  # the blocks q, q̇, θ, θ̇ (and q_d, q̇_d, q̈_d)
        C = np.zeros((3 * n, 4 * n))
        C[b[0], b[0]] = C[b[1], b[1]] = eye
        if self.tau_out:  # τ = K(θ − q)
            C[b[2], b[0]], C[b[2], b[2]] = -K, K
        else:
            C[b[2], b[3]] = eye
        self.g_lin = np.asarray(self.arm.gravity(q), float)
        self.z_lin = np.concatenate([q, np.zeros(n), q + self.g_lin / self.K, np.zeros(n)])
        if self.consistent:  # the rows are reference states already (``reference_states``), less z*
            return self.condensed(Ad, Bd, C, np.eye(4 * n))
        iK = np.diag(1.0 / self.K)
        G = self.body.gravity_jacobian(q)
        # reference state of a row [q_d − q*, q̇_d, q̈_d]: (δq, q̇, δθ, θ̇) about z*
        S = np.zeros((4 * n, 3 * n))
        S[b[0], b[0]] = S[b[1], b[1]] = S[b[3], b[1]] = eye
        S[b[2], b[0]], S[b[2], b[2]] = eye + iK @ G, iK @ M
        return self.condensed(Ad, Bd, C, S)

    def reference_states(self, rows: np.ndarray) -> np.ndarray:
        """The consistent reference states of ``rows`` (m, 4, n) [q_d, q̇_d, q̈_d, q⃛_d]: (m, 4, n)
        [q_d, q̇_d, θ_ref, θ̇_ref] [rad, rad/s] (module docstring)."""
        body, iK = self.body, 1.0 / self.K
        out = np.empty((len(rows), 4, self.n))
        for j, (qd, dqd, ddqd, dddqd) in enumerate(np.asarray(rows, dtype=float)):
            tau = body.rnea(qd, dqd, ddqd)
            dtau = body.rnea_rate(qd, dqd, ddqd, ddqd, dddqd)
            out[j] = qd, dqd, qd + iK * tau, dqd + iK * dtau
        return out

    def _consistent_reference(self, r: np.ndarray) -> np.ndarray:
        """The QP's reference term: each row's state less z*, flattened; the rows the last window
        shares with this one (shifted by one period) keep their states."""
        rows = np.asarray(self.rows(r), dtype=float)
        last = self._last
        if last is not None and len(last[0]) == len(rows) > 1 and np.array_equal(last[0][1:], rows[:-1]):
            states = np.concatenate((last[1][1:], self.reference_states(rows[-1:])))
        elif last is not None and np.array_equal(last[0], rows):
            states = last[1]
        else:
            states = self.reference_states(rows)
        self._last = (rows.copy(), states)
        return (states - self.z_lin.reshape(4, self.n)).ravel()

    def compute(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        mpc = self.model_at(y[0])
        z = y[:4].ravel() - self.z_lin
        ref = self._consistent_reference(r) if self.consistent else self.reference(r, self.q_lin)
        f = mpc.linear_term(z, ref)
        lo, hi = -self.tau_max - self.g_lin, self.tau_max - self.g_lin
        mpc.lb[:] = np.tile(lo, mpc.N_C)
        mpc.ub[:] = np.tile(hi, mpc.N_C)
        U, seconds, status = mpc.solve(f, mpc.lb, mpc.ub)
        tau_m = U[: self.n] + self.g_lin
        return ArmOutput(tau_m, tau_m.copy(), np.zeros(self.n), seconds, status)

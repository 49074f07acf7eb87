"""MPC-fast: MPC on the fast torque dynamics (19) under the link-side law (10).

The slow command τ_m,slow is the slow component (8) of the SP law with the gains' γ_rf
(1 in Table I: no shaping, so τ_m,slow = τ_d). The MPC state is z = [τ_fast, τ̇_fast] with
τ_fast = τ − τ_slow from (15). Decision (README "Model notes"): τ̇_fast = τ̇ − τ̇_slow, with
τ̇_slow from differentiating (10) and (14) along the measured motion, q̈ = (τ − g(q) − d_q q̇)/M
from (1) (τ_ext is unknown to the controller) and the reference's jerk by a difference over
one step. Eq. (16) drops τ̇_slow (it vanishes as ε → 0); at K = 362 N·m/rad it does not:
the link-side D_q feeds the vibration back and the loop is left with damping ratio 0.03.
``fast_rate="literal"`` is eq. (16) as printed, τ̇_fast = τ̇: the weights (M, B_d) of τ̇_slow's
terms are set to 0 at construction, so a step's arithmetic is the same either way.
With ``K_O > 0`` (``MPCFastObserved``) the external torque, left out of (12) and so of (14),
is estimated and put back: see that class. The MPC regulates z to zero with input τ_m,fast; the bounds keep the total
τ_m,slow + τ_m,fast within ±τ_max at every step of N_C (τ_m,slow held over the horizon).

This is the controller of the lab's 1 kHz loop, so ``compute`` is written flat.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from fjmpc_lab.engine.controllers.arrays import ArrayLaw, Out, rows, stack
from fjmpc_lab.engine.controllers.base import ControlOutput, MPCStructure, RefRows
from fjmpc_lab.engine.controllers.mpc import MPCController
from fjmpc_lab.engine.controllers.mpc_arrays import QPArrays
from fjmpc_lab.engine.controllers.singular_perturbation import (
    SPLaw,
    desired_torque,
    link_inertia,
    quasi_steady_torque,
    stacked_gains,
)
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.plant import zoh

_new = tuple.__new__


def fast_model(joint: JointParams) -> tuple[np.ndarray, np.ndarray]:
    """A_fast and E_fast of eq. (19)."""
    K, M, B = joint.K, joint.M, joint.B
    A = np.array([[0.0, 1.0], [-K * (1.0 / M + 1.0 / B), 0.0]])
    E = np.array([[0.0], [K / B]])
    return A, E


class MPCFastArrays(QPArrays["MPCFast"]):
    """``MPCFast.compute`` on arrays of runs (``fjmpc_lab.engine.controllers.arrays``); z has two
    states, so U* = G_z z is written out, and a run whose U* leaves its bounds takes its own
    controller's QP (``solve_state``) on its z."""

    def __init__(self, ctrls: Sequence[MPCFast], R: np.ndarray | None = None) -> None:
        super().__init__(ctrls, R)
        self.sp = stacked_gains([c.law for c in ctrls])
        self.d_q = stack([c.joint.d_q for c in ctrls])
        self.M_r: Any = stack([c.M_r for c in ctrls])  # τ̇_slow's weights (M, B_d), 0 for the literal (16)
        self.B_r = stack([c.B_r for c in ctrls])

    def step(self, y: tuple[np.ndarray, ...], r: np.ndarray, k: int, alive: np.ndarray) -> Out:
        t0 = time.perf_counter()
        q, dq, _, _, tau, dtau = y
        qd, dqd, ddqd = rows(r, 0)
        sp, M, Ts = self.sp, self.M, self.Ts
        J = sp.inertia
        if self.gravity:
            g, dg = self.mgl * np.sin(q), self.mgl * np.cos(q) * dq
        else:
            g = dg = np.zeros(self.n)
        tau_d = desired_torque(g, q, dq, qd, dqd, ddqd, J, sp.K_q, sp.D_q)  # (10)
        tau_slow = quasi_steady_torque(tau_d, g, M, sp.B_d, J)  # (14) with (8)
        slow = sp.gamma * tau_d - sp.K_T * tau_slow
        ddq = (tau - g - self.d_q * dq) / M
        jerk = (rows(r, 1)[2] - ddqd) / Ts
        dtau_d = desired_torque(dg, dq, ddq, dqd, ddqd, jerk, J, sp.K_q, sp.D_q)
        z0, z1 = tau - tau_slow, dtau - quasi_steady_torque(dtau_d, dg, self.M_r, self.B_r, J)
        U = self.Gz[:, 0] * z0
        U += self.Gz[:, 1] * z1
        lo, hi = -self.tau_max - slow, self.tau_max - slow
        inside = (lo <= U.min(axis=0)) & (U.max(axis=0) <= hi)
        own = self.constrained(U, lo, hi, inside, alive)
        fast = U[0].copy()
        seconds = time.perf_counter() - t0
        live = max(int(alive.sum()), 1)
        solve = np.full(self.n, seconds / live)
        status = np.zeros(self.n)
        for i in own:
            fast[i], solve[i], status[i] = self.ctrls[i].mpc.solve_state(
                (float(z0[i]), float(z1[i])), float(lo[i]), float(hi[i])
            )
        return slow + fast, slow, fast, solve, status


class MPCFast(MPCController):
    """MPC on the torque vibration (19); the link-side PD (10) gives the slow part.

    Attributes:
        M_r, B_r: the weights of τ̇_d and ġ in the τ̇_slow that τ̇_fast subtracts, (M, B_d)
            [kg·m²] with ``fast_rate="corrected"``, (0, 0) for the literal (16).
    """

    name = "mpc-fast"
    preset = {"omega_n": 15.0, "zeta": 1.0, "Q_y": (1.0, 5e-3), "Q_u": (1.3,)}
    uses = frozenset(
        {
            *("omega_n", "zeta", "gamma_rf", "zeta_f", "N_P", "N_C", "Q_y", "Q_u", "solver", "terminal_cost"),
            *("fast_rate", "K_O"),
        }
    )
    uses_sp_law = True
    mpc_structure = MPCStructure("fast torque dynamics (19), z = [τ_fast, τ̇_fast]", states=2, order=0)
    color = "tab:blue"
    paper_table2 = (0.0803, 0.7692)
    array_law: ClassVar[type[ArrayLaw[Any]] | None] = MPCFastArrays
    separation = "fjmpc_lab.analysis.eigen:mpc_fast_separation"

    @classmethod
    def variant(cls, gains: Gains) -> type[MPCFast]:
        """``MPCFastObserved`` when the τ_ext observer is on (``K_O > 0``), else this class."""
        return MPCFastObserved if gains.K_O > 0.0 and cls is MPCFast else cls

    @classmethod
    def impedance_inertia(cls, joint: JointParams, gains: Gains) -> float:
        """M + B_d [kg·m²] (B_d = B/γ_rf): K_q = (M + B_d)·ω_n² of (10)."""
        return link_inertia(joint, gains)

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        self.law = law = SPLaw(joint, gains)
        Ad, Bd = zoh(*fast_model(joint), joint.Ts)
        self.mpc = self.condensed(Ad, Bd, np.eye(2))
        self.preview = 1  # one row ahead for the reference's jerk
        # τ̇_fast = τ̇ − (M_r τ̇_d + B_r ġ)/(M + B_d): (M_r, B_r) = (M, B_d) subtracts τ̇_slow, (0, 0) is (16)
        self.M_r, self.B_r = (joint.M, law.B_d) if gains.fast_rate == "corrected" else (0.0, 0.0)
        # constants of the flat compute, in one tuple
        self._c = (
            joint.K,
            joint.M,
            joint.Ts,
            joint.d_q,
            joint.mgl,
            joint.tau_max,
            law.inertia,
            law.K_q,
            law.D_q,
            law.B_d,
            law.gamma,
            law.K_T,
            self.M_r,
            self.B_r,
        )

    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        q, dq, _, _, tau, dtau = x  # the measurement; τ, τ̇ from the torque sensor
        qd, dqd, ddqd, _ = r[0]
        K, M, Ts, d_q, mgl, tau_max, J, K_q, D_q, B_d, gamma, K_T, M_r, B_r = self._c  # J = M + B_d
        g, dg = (mgl * math.sin(q), mgl * math.cos(q) * dq) if mgl else (0.0, 0.0)
        tau_d = desired_torque(g, q, dq, qd, dqd, ddqd, J, K_q, D_q)  # (10)
        tau_slow = quasi_steady_torque(tau_d, g, M, B_d, J)  # (14) with (8)
        slow = gamma * tau_d - K_T * tau_slow  # the slow component of (8)
        # time derivatives of (10) and (14) along the measured motion (both are linear)
        ddq = (tau - g - d_q * dq) / M
        dtau_d = desired_torque(dg, dq, ddq, dqd, ddqd, (r[1][2] - ddqd) / Ts, J, K_q, D_q)
        z = (tau - tau_slow, dtau - quasi_steady_torque(dtau_d, dg, M_r, B_r, J))
        fast, seconds, status = self.mpc.solve_state(z, -tau_max - slow, tau_max - slow)
        # tuple.__new__ skips NamedTuple's Python-level __new__ (0.4 µs a step)
        return _new(ControlOutput, (slow + fast, slow, fast, seconds, status))


class MPCFastObserved(MPCFast):
    """MPC-fast with the external torque estimated and put into the quasi-steady torque (14).

    Eq. (12) is (4)–(5) with τ_ext left out, so (14) is the slow manifold of a free link.
    Pressed by a steady τ_ext, the joint then holds τ = g − τ_ext while (14) still expects
    (M τ_d + B_d g)/(M + B_d): MPC-fast regulates the difference away and the link yields
    with about 0.4·K_q (141 against K_q = 360 N·m/rad at Table I), not with the K_q that (10)
    asks for. With τ̂_ext, n becomes n − τ̂_ext in (14) and q̈ = (τ − g − d_q q̇ + τ̂_ext)/M in
    τ̇_slow, and at rest τ = τ_d: the link's stiffness is K_q.

    τ̂_ext is the residual r of the link's generalised momentum p = M q̇ (De Luca and
    Mattone's observer, as on the DLR arms): r = K_O (p − p₀ − ∫(τ − g − d_q q̇ + r) dt),
    so ṙ = K_O (τ_ext − r), a first-order lag of 1/K_O [s]; integrated by Euler at Ts. Its
    dτ̂_ext/dt is taken as 0 in τ̇_slow (the difference of r over a step feeds its lag back
    into the MPC: peak τ_m 29 against 18 N·m on a 10 N·m push at K_O = 100).

    The observer is state kept from step to step (``stateless = False``): the momentum at
    the first step is p₀ and r starts at 0 (no external torque assumed then). Since r obeys
    its own equation, the closed loop's eigenvalues are MPC-fast's and −K_O.
    """

    stateless = False
    array_law = None

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        super().__init__(joint, gains)
        self.K_O = gains.K_O  # [1/s]
        self.r = 0.0  # τ̂_ext [N·m]
        self._p0: float | None = None  # M q̇ at the first step [N·m·s]
        self._integral = 0.0  # ∫(τ − g − d_q q̇ + r) dt [N·m·s]

    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        q, dq, _, _, tau, dtau = x
        qd, dqd, ddqd, _ = r[0]
        K, M, Ts, d_q, mgl, tau_max, J, K_q, D_q, B_d, gamma, K_T, M_r, B_r = self._c
        g, dg = (mgl * math.sin(q), mgl * math.cos(q) * dq) if mgl else (0.0, 0.0)
        if self._p0 is None:
            self._p0 = M * dq
        ext = self.r = self.K_O * (M * dq - self._p0 - self._integral)  # τ̂_ext
        self._integral += Ts * (tau - g - d_q * dq + ext)
        tau_d = desired_torque(g, q, dq, qd, dqd, ddqd, J, K_q, D_q)  # (10)
        tau_slow = quasi_steady_torque(tau_d, g - ext, M, B_d, J)  # (14), n − τ̂_ext
        slow = gamma * tau_d - K_T * tau_slow
        ddq = (tau - g - d_q * dq + ext) / M
        dtau_d = desired_torque(dg, dq, ddq, dqd, ddqd, (r[1][2] - ddqd) / Ts, J, K_q, D_q)
        z = (tau - tau_slow, dtau - quasi_steady_torque(dtau_d, dg, M_r, B_r, J))
        fast, seconds, status = self.mpc.solve_state(z, -tau_max - slow, tau_max - slow)
        return _new(ControlOutput, (slow + fast, slow, fast, seconds, status))

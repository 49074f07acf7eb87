"""MPC-fast per joint on the arm: n independent QPs on the fast torque dynamics (19).

The slow command is the arm's SP law (``sp.ArmSPLaw``: (10) with M(q), τ_slow by RNEA). Joint i's
QP is the single joint's (``fjmpc_lab.engine.controllers.mpc_fast.MPCFast``, built on a
``JointParams`` with M = M_i = M_ii(0) (``sp.fast_inertia``), its own K_i, B_i, τ_max,i): state
z_i = [τ_i − τ_slow,i, τ̇_i − τ̇_slow,i], input τ_m,fast,i, bounds keeping
τ_m,slow,i + τ_m,fast,i within ±τ_max,i. Each QP has N_C variables; the coupling of the fast
subsystem through M(q)⁻¹'s off-diagonal entries, and M(q)'s change with q, is what the n QPs leave to feedback.

τ̇_slow, as the joint's ``fast_rate="corrected"``: the rate of τ_slow = M(q)a_d + C q̇ + g along
the measured motion, q̈ = M(q)⁻¹(τ − C q̇ − g) (τ_ext unknown to the controller), ȧ_d with the
reference's jerk by a difference over one step (``RigidBody.rnea_rate``); ``"literal"`` drops it
as eq. (16). With a constant diagonal M (and no C, g) each joint's command is the single
joint's MPC-fast on that joint (tests/test_arm_control.py).

On a compiled ``FastArm`` (its ``rigid_body()``) the law, the RNEA terms and every joint's
unconstrained check are one C call (``arm_fast.MPCFastLaw``, the same operations in the same
order: the same numbers, tests/test_arm_flat.py); only a joint whose U* leaves its bounds
solves its QP in Python. ``ArmRunner`` goes further and runs whole periods in C
(``flat_law``, ``FastArm.mpc_fast_periods``).

With ``K_O > 0`` (``ArmMPCFastObserved``, as the joint's ``MPCFastObserved``) a momentum observer
estimates τ_ext and puts it into (14); it runs in Python (the C law has no τ̂_ext).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fjmpc_lab.engine.arm_control.base import STATUS_FALLBACK, STATUS_OK, ArmController, ArmOutput
from fjmpc_lab.engine.arm_control.rigid import RigidBody
from fjmpc_lab.engine.arm_control.sp import ArmSPLaw
from fjmpc_lab.engine.controllers.mpc_fast import MPCFast
from fjmpc_lab.engine.params import Gains, JointParams


def joint_params(arm: Any, i: int, M: float) -> JointParams:
    """Joint i of ``arm`` as a single joint with link inertia ``M`` [kg·m²] (no gravity)."""
    p = arm.params
    return JointParams(
        M=float(M),
        B=float(arm.B[i]),
        K=float(arm.K[i]),
        tau_max=float(arm.tau_max[i]),
        Ts=p.Ts,
        d_theta=float(arm.d_theta[i]),
    )


class ArmMPCFast(ArmController):
    """n single-joint MPC-fast QPs under the arm's link-side law."""

    name = "mpc-fast"
    has_qp = True

    @classmethod
    def variant(cls, gains: Gains) -> type[ArmMPCFast]:
        """``ArmMPCFastObserved`` when the τ_ext observer is on (``K_O > 0``), else this class."""
        return ArmMPCFastObserved if gains.K_O > 0.0 and cls is ArmMPCFast else cls

    def __init__(self, arm: Any, gains: Gains) -> None:
        super().__init__(arm, gains)
        self.law = law = ArmSPLaw(arm, gains)
        #: the single joint's controllers whose QPs (``.mpc``) the joints solve
        self.joints = [MPCFast(joint_params(arm, i, law.M_fast[i]), gains) for i in range(self.n)]
        self.preview = 1  # one row ahead for the reference's jerk
        self.corrected = gains.fast_rate == "corrected"
        self.Ts = float(arm.params.Ts)
        # constants of the flat compute (the lab's 1 kHz loop: plain floats beat numpy on n entries)
        w, z = law.omega_n, law.zeta
        self._c = (w * w, 2.0 * z * w, law.gamma, law.K_T, law.B_d.tolist(), self.tau_max.tolist(), self.Ts)
        self._solve = [c.mpc.solve_state for c in self.joints]
        # a compiled body (``FastArm.rigid_body()``) computes the law and the QPs' check in one C
        # call, the same operations as below; the default solver's exact check only
        self._c_law = None
        make = getattr(law.body, "mpc_fast_law", None)
        if callable(make) and all(c.mpc.exact_check for c in self.joints):
            self._c_law = make(*self._constants())

    def flat_law(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The constants of ``compute`` for a compiled period (``FastArm.mpc_fast_periods``):
        law = [ω_n², 2ζω_n, γ_rf, K_T, Ts, corrected, B_d (n), τ_max (n)] and G (n, N_C, 2), each
        joint's gain z ↦ U* (read off its own map, so the same floats); None where the C period
        would not be this ``compute``: a backend called every period (not the exact check), or a
        subclass's own ``compute``."""
        if type(self).compute is not ArmMPCFast.compute or not all(c.mpc.exact_check for c in self.joints):
            return None
        return self._constants()

    def _constants(self) -> tuple[np.ndarray, np.ndarray]:
        w2, c2, gamma, K_T, B_d, tau_max, Ts = self._c
        law = np.array([w2, c2, gamma, K_T, Ts, 1.0 if self.corrected else 0.0, *B_d, *tau_max])
        # column j of the gain is its map of the unit state e_j (k_j·1 + k_other·0: exactly k_j)
        G = np.array([[c.mpc.unconstrained((1.0, 0.0)), c.mpc.unconstrained((0.0, 1.0))] for c in self.joints])
        return law, np.ascontiguousarray(G.transpose(0, 2, 1))

    def compute(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        if self._c_law is not None:
            return self._compute_c(y, r)
        w2, c2, gamma, K_T, B_d, tau_max, Ts = self._c
        body, rng = self.law.body, range(self.n)
        q, dq, _, _, tau, dtau = y.tolist()
        qd, dqd, ddqd = r[0, :3].tolist()
        # the link-side law (10) with M(q), τ_slow = M(q)a_d + C q̇ + g (``ArmSPLaw.slow``, in floats)
        a = [ddqd[i] - w2 * (q[i] - qd[i]) - c2 * (dq[i] - dqd[i]) for i in rng]
        a_arr = np.array(a)
        ts = body.rnea(y[0], y[1], a_arr).tolist()
        slow = [gamma * (ts[i] + B_d[i] * a[i]) - K_T * ts[i] for i in rng]  # (8)
        if self.corrected:  # τ̇_slow along the measured motion, the reference's jerk over one step
            ddq_arr = body.forward(y[0], y[1], y[4])
            ddq, ddqd1 = ddq_arr.tolist(), r[1][2].tolist()
            da = [(ddqd1[i] - ddqd[i]) / Ts - w2 * (dq[i] - dqd[i]) - c2 * (ddq[i] - ddqd[i]) for i in rng]
            rate = body.rnea_rate(y[0], y[1], ddq_arr, a_arr, np.array(da)).tolist()
        else:
            rate = [0.0] * self.n
        fast = [0.0] * self.n
        seconds, status = 0.0, STATUS_OK
        # each joint's QP through the joint's own flat path (``CondensedMPC.solve_state``: the exact
        # unconstrained check in floats, the backend only when a bound is active), so solve_s is
        # the sum of n single-joint QP times, comparable with the joint's and the coupled MPCs'
        for i, solve in enumerate(self._solve):
            fast[i], sec, st = solve((tau[i] - ts[i], dtau[i] - rate[i]), -tau_max[i] - slow[i], tau_max[i] - slow[i])
            seconds += sec
            if st != STATUS_OK:
                status = STATUS_FALLBACK
        total = [slow[i] + fast[i] for i in rng]
        return ArmOutput(np.array(total), np.array(slow), np.array(fast), seconds, status)

    def _compute_c(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        """``compute`` with the law and the QPs' unconstrained check in C (``MPCFastLaw``); a joint
        whose U* leaves its bounds solves its QP here, from the same z and bounds."""
        n, tau_max = self.n, self._c[5]
        out = self._c_law(y, r)  # type: ignore[misc]
        slow, fast, seconds, status = out[:n], out[n : 2 * n], out[5 * n], STATUS_OK
        for i in range(n):
            if out[4 * n + i] == 0.0:  # a bound active: the backend's QP
                z = (out[2 * n + i], out[3 * n + i])
                fast[i], sec, st = self._solve[i](z, -tau_max[i] - slow[i], tau_max[i] - slow[i])
                seconds += sec
                if st != STATUS_OK:
                    status = STATUS_FALLBACK
        total = [slow[i] + fast[i] for i in range(n)]
        return ArmOutput(np.array(total), np.array(slow), np.array(fast), seconds, status)


class ArmMPCFastObserved(ArmMPCFast):
    """MPC-fast on the arm with τ_ext estimated and put into the quasi-steady torque (14).

    The joint's ``MPCFastObserved`` on n links. τ̂_ext is the residual r of the links' momentum
    p = M(q)q̇, whose rate is ṗ = τ + τ_ext + C(q, q̇)ᵀq̇ − g(q) (Ṁ = C + Cᵀ; De Luca and Mattone):
    r = K_O·(p − p₀ − ∫(τ + Cᵀq̇ − g + r) dt), so ṙ = K_O·(τ_ext − r) joint by joint, integrated by
    Euler at Ts as the joint's, p₀ the first period's momentum and r = 0 then.

    On the slow manifold with τ_ext, B_d⁻¹(τ_d − τ) = M(q)⁻¹(τ + τ̂_ext − C q̇ − g) gives

        τ_slow = M(q)a_d + C q̇ + g − (I + M(q)B_d⁻¹)⁻¹ τ̂_ext   [N·m]

    (n = 1: the joint's n − τ̂_ext in (14), B_d/(M + B_d)·τ̂_ext), and τ̇_slow reads
    q̈ = M(q)⁻¹(τ + τ̂_ext − C q̇ − g), with τ̂_ext and the factor held over the step (the joint's
    dτ̂_ext/dt = 0). At rest with r = τ_ext the QPs leave τ = τ_d, and (10) gives
    (M(q) + B_d)·ω_n²·(q − q_d) = τ_ext: the stiffness SP shows, where MPC-fast without the
    observer yields with another (its shoulder against a push at the tip, README).
    """

    stateless = False

    def __init__(self, arm: Any, gains: Gains) -> None:
        super().__init__(arm, gains)
        self._c_law = None  # (the compiled law has no τ̂_ext)
        self.K_O = float(gains.K_O)  # [1/s]
        self._links = RigidBody(arm.params.urdf)  # M(q) and Cᵀq̇ − g (a compiled twin has no C)
        self.reset()

    def reset(self) -> None:
        """The observer as at the first period: r = 0, p₀ taken then."""
        self.r = np.zeros(self.n)  # τ̂_ext [N·m]
        self._p0: np.ndarray | None = None  # M q̇ at the first period [N·m·s]
        self._integral = np.zeros(self.n)  # ∫(τ + Cᵀq̇ − g + r) dt [N·m·s]

    def compute(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        w2, c2, gamma, K_T, B_d, tau_max, Ts = self._c
        q, dq, tau, dtau = y[0], y[1], y[4], y[5]
        M, h = self._links.momentum_terms(q, dq)
        p = M @ dq
        if self._p0 is None:
            self._p0 = p.copy()
        ext = self.r = self.K_O * (p - self._p0 - self._integral)
        self._integral = self._integral + Ts * (tau + h + ext)
        qd, dqd, ddqd = r[0, 0], r[0, 1], r[0, 2]
        a = ddqd - w2 * (q - qd) - c2 * (dq - dqd)
        body, b_d = self.law.body, np.asarray(B_d)
        rigid = body.rnea(q, dq, a)  # M(q)a_d + C q̇ + g
        ts = rigid - np.linalg.solve(np.eye(self.n) + M / b_d, ext)  # (M/b_d: M·B_d⁻¹, column j over B_d,j)
        slow = gamma * (rigid + b_d * a) - K_T * ts  # (8) with τ_d = τ_slow,free + B_d a_d, (10)
        if self.corrected:
            ddq = body.forward(q, dq, tau + ext)
            da = (r[1, 2] - ddqd) / Ts - w2 * (dq - dqd) - c2 * (ddq - ddqd)
            rate = body.rnea_rate(q, dq, ddq, a, da)
        else:
            rate = np.zeros(self.n)
        fast = np.zeros(self.n)
        seconds, status = 0.0, STATUS_OK
        for i, solve in enumerate(self._solve):
            z = (float(tau[i] - ts[i]), float(dtau[i] - rate[i]))
            fast[i], sec, st = solve(z, -tau_max[i] - slow[i], tau_max[i] - slow[i])
            seconds += sec
            if st != STATUS_OK:
                status = STATUS_FALLBACK
        return ArmOutput(slow + fast, slow, fast, seconds, status)

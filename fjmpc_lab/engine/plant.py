"""The flexible joint, eqs. (1)-(2), stepped over one control period.

State x = [q, q̇, θ, θ̇] (link and motor position [rad] and velocity [rad/s]); inputs
u = [τ_m, τ_ext] [N·m], held over Ts (zero-order hold). Without gravity and Coulomb
friction the joint is linear and one step is the exact discretisation x⁺ = A_d x + B_d u
(matrix exponential). With gravity (mgl > 0) or motor-side Coulomb friction (``coulomb``
> 0) a fixed-step RK4 with ``substeps`` sub-steps integrates it.

Coulomb friction acts on the motor side, where the paper places the dominant friction of a
flexible joint (the gear's, Sec. II): τ_c·tanh(θ̇/v_s) with v_s = ``V_S``. The smoothing keeps
the right-hand side smooth, so the fixed-step RK4 stays fourth-order accurate; its steepest
slope τ_c/v_s acts like a viscous damping whose rate τ_c/(v_s·B) (≈ 330 s⁻¹ for τ_c = 2 N·m)
is resolved by the 0.1 ms sub-steps (h·rate ≈ 0.03, far inside RK4's stability limit 2.8).
That model never sticks (a gear at rest under a torque below τ_c creeps at
v_s·artanh(τ/τ_c)). With ``friction`` (a ``GearFriction``, ``plant.stiction``) the gear
friction is instead the LuGre-type model of ``fjmpc_lab.engine.friction``: Stribeck curve,
load-dependent level, a bristle deflection z that the plant keeps between steps (``z``, the
fifth state, not part of x), integrated by ``_lugre`` in ``LUGRE_SUBSTEPS`` sub-steps. Off by
default; when off nothing here changes (the three writings below are untouched).

With ``link`` (a ``FlexLink``, ``plant.link_mode``) the link bends: a load beyond a spring
(``fjmpc_lab.engine.flexlink``), its state (q_t, q̇_t) kept by the plant between steps
(``tip``), stepped by RK4 (or with the sticking gear, by ``_lugre``'s scheme).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.linalg import expm

from fjmpc_lab.engine.flexlink import FlexLink, lugre_period, rk4_period
from fjmpc_lab.engine.friction import GearFriction
from fjmpc_lab.engine.params import JointParams

#: velocity scale of the smoothed Coulomb friction τ_c·tanh(θ̇/v_s) [rad/s]: at |θ̇| = 3·v_s
#: the friction is 99.5 % of τ_c; 0.01 rad/s is below what a 1 kHz difference of a 20-bit
#: encoder resolves (6e-3 rad/s), so the smoothing hides nothing a controller could see
V_S = 0.01
SUBSTEPS = 10  #: RK4 sub-steps per period of the nonlinear joint (0.1 ms at 1 kHz)
LUGRE_SUBSTEPS = 100  #: sub-steps per period with the sticking gear (10 µs: σ1/B·h = 0.008)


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
    """Exact zero-order-hold discretisation of ẋ = A x + E u over Ts [s]: (A_d, B_d).

    A (…, n, n) and E (…, n, m) may be stacks of models (one expm of the stack)."""
    n, m = E.shape[-2:]
    aug = np.zeros((*A.shape[:-2], n + m, n + m))
    aug[..., :n, :n] = A
    aug[..., :n, n:] = E
    phi = expm(aug * Ts)
    return phi[..., :n, :n], phi[..., :n, n:]


def joint_accelerations(
    K: Any,
    d_q: Any,
    d_theta: Any,
    mgl: Any,
    tau_c: Any,
    iM: Any,
    iB: Any,
    tau_m: Any,
    tau_ext: Any,
    sin: Any,
    tanh: Any,
) -> Callable[[Any, Any, Any, Any], tuple[Any, Any]]:
    """Eqs. (1)-(2) with gravity and the motor's smoothed Coulomb friction, as the function
    (q, q̇, θ, θ̇) ↦ (q̈, θ̈) [rad/s²] that ``rk4_joint`` integrates, τ_m and τ_ext [N·m] held.

    The parameters (iM = 1/M, iB = 1/B) and inputs are floats for one run (``sin``, ``tanh``
    from ``math``) or arrays of runs (from numpy): one writing of the equations for both."""
    iv = 1.0 / V_S

    def acc(q: Any, dq: Any, th: Any, dth: Any) -> tuple[Any, Any]:
        tau = K * (th - q)
        return (
            (tau - d_q * dq - mgl * sin(q) + tau_ext) * iM,
            (tau_m - tau - d_theta * dth - tau_c * tanh(dth * iv)) * iB,
        )

    return acc


def rk4_joint(
    acc: Callable[[Any, Any, Any, Any], tuple[Any, Any]], x: Sequence[Any] | np.ndarray, h: float, substeps: int
) -> tuple[Any, Any, Any, Any]:
    """``substeps`` classical RK4 steps of h [s] of the joint whose accelerations are
    (q̈, θ̈) = acc(q, q̇, θ, θ̇); x = (q, q̇, θ, θ̇) as floats, or as arrays of many runs at once."""
    h2, h6 = 0.5 * h, h / 6.0
    q, dq, th, dth = x
    for _ in range(substeps):
        a1, b1 = acc(q, dq, th, dth)
        v2, w2 = dq + h2 * a1, dth + h2 * b1
        a2, b2 = acc(q + h2 * dq, v2, th + h2 * dth, w2)
        v3, w3 = dq + h2 * a2, dth + h2 * b2
        a3, b3 = acc(q + h2 * v2, v3, th + h2 * w2, w3)
        v4, w4 = dq + h * a3, dth + h * b3
        a4, b4 = acc(q + h * v3, v4, th + h * w3, w4)
        q = q + h6 * (dq + 2.0 * v2 + 2.0 * v3 + v4)
        th = th + h6 * (dth + 2.0 * w2 + 2.0 * w3 + w4)
        dq = dq + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        dth = dth + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    return q, dq, th, dth


class Plant:
    """One flexible joint with its drive; ``step`` advances the state by Ts.

    Args:
        params: the joint's (true) parameters.
        substeps: RK4 sub-steps per period when the joint is nonlinear.
        coulomb: motor-side Coulomb friction τ_c [N·m], smoothed as τ_c·tanh(θ̇/V_S).
        friction: the sticking gear friction in place of that (None: off); the plant then keeps
            its bristle deflection ``z`` [rad] between steps.
        link: the link's structural mode (f_s [Hz], share ρ, damping ratio ζ_s), None: rigid;
            the plant then keeps the load's state ``tip`` (q_t [rad], q̇_t [rad/s]) between steps.
    """

    def __init__(
        self,
        params: JointParams,
        substeps: int = SUBSTEPS,
        coulomb: float = 0.0,
        friction: GearFriction | None = None,
        link: tuple[float, float, float] | None = None,
    ) -> None:
        self.params = params
        self.coulomb = coulomb
        self.friction = friction
        self.z = 0.0  #: the bristle deflection of ``friction`` [rad]
        self.link = FlexLink(params.M, *link) if link else None
        self.tip: tuple[float, float] | None = None  #: the load's (q_t, q̇_t) with ``link``; None: at the hub's
        self.linear = not params.mgl and not coulomb and friction is None and self.link is None
        self.A, self.E = continuous_model(params)
        self.Ad, self.Bd = zoh(self.A, self.E, params.Ts)
        self.substeps = substeps
        # [A_d | B_d] as 24 floats, row by row: for 4 states plain float arithmetic on
        # locals beats a numpy call (0.9 µs against 1.6 µs a step here)
        self._flat = tuple(np.hstack([self.Ad, self.Bd]).ravel().tolist())
        #: ``step`` for this plant, chosen once (the hot loop calls it without a branch)
        self.stepper: Callable[[Sequence[float], float, float], tuple[float, ...]] = (
            self._flex
            if self.link is not None
            else self._zoh
            if self.linear
            else self._lugre
            if friction is not None
            else self._rk4_friction
            if coulomb
            else self._rk4_gravity
        )

    def step(self, x: Sequence[float], tau_m: float, tau_ext: float = 0.0) -> tuple[float, ...]:
        """State after one period with τ_m and τ_ext [N·m] held, as a tuple (q, q̇, θ, θ̇)."""
        return self.stepper(x, tau_m, tau_ext)

    def _rk4_gravity(self, x: Sequence[float], tau_m: float, tau_ext: float) -> tuple[float, ...]:
        return tuple(self._rk4(np.asarray(x, dtype=float), tau_m, tau_ext).tolist())

    def _zoh(self, x: Sequence[float], tau_m: float, tau_ext: float) -> tuple[float, ...]:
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
        # the gravity-only joint keeps the matrix form A s + E u + g sin q rather than
        # ``joint_accelerations``: the two round differently (~1e-15), and every gravity run of
        # ``simulate`` would move by that (results are kept bit for bit)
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

    def _rk4_friction(self, x: Sequence[float], tau_m: float, tau_ext: float) -> tuple[float, ...]:
        """RK4 with Coulomb friction (and gravity if any), in floats: for four states plain
        arithmetic is ~8× faster than numpy's small-array calls."""
        p = self.params
        acc = joint_accelerations(
            p.K, p.d_q, p.d_theta, p.mgl, self.coulomb, 1.0 / p.M, 1.0 / p.B, tau_m, tau_ext, math.sin, math.tanh
        )
        return rk4_joint(acc, x, p.Ts / self.substeps, self.substeps)

    def _lugre(self, x: Sequence[float], tau_m: float, tau_ext: float) -> tuple[float, ...]:
        """One period with the sticking gear: per sub-step the link's and the motor's speeds by
        their accelerations (explicit), the bristle deflection z by its exact solution for the
        sub-step's θ̇ (``GearFriction.step``'s scheme: z's equation is stiff while sliding), the
        positions by the mean speeds. First order; tests/test_stiction.py checks it against Radau."""
        p, f = self.params, self.friction
        assert f is not None
        K, M, B, d_q, d_th, mgl = p.K, p.M, p.B, p.d_q, p.d_theta, p.mgl
        bristles = f.bristles
        n = LUGRE_SUBSTEPS
        h = p.Ts / n
        q, dq, th, dth = x
        z = self.z
        for _ in range(n):
            tau = K * (th - q)
            z_new, gear = bristles(z, dth, tau, h)
            dq_new = dq + h * (tau - d_q * dq - (mgl * math.sin(q) if mgl else 0.0) + tau_ext) / M
            dth_new = dth + h * (tau_m - tau - d_th * dth - gear) / B
            q += 0.5 * h * (dq + dq_new)
            th += 0.5 * h * (dth + dth_new)
            dq, dth, z = dq_new, dth_new, z_new
        self.z = z
        return q, dq, th, dth

    def _flex(self, x: Sequence[float], tau_m: float, tau_ext: float) -> tuple[float, ...]:
        """One period of the bending link (``flexlink``): RK4, or the sticking gear's scheme."""
        p, link = self.params, self.link
        assert link is not None
        joint = (p.K, p.B, p.d_q, p.d_theta, p.mgl)
        tip = self.tip if self.tip is not None else (x[0], x[1])
        if self.friction is not None:
            n = LUGRE_SUBSTEPS
            xs, self.tip, self.z = lugre_period(
                link, joint, tuple(x), tip, self.z, tau_m, tau_ext, self.friction, p.Ts / n, n
            )
        else:
            xs, self.tip = rk4_period(
                link, joint, tuple(x), tip, tau_m, tau_ext, (self.coulomb, V_S), p.Ts / self.substeps, self.substeps
            )
        return xs

    def derivative(self, x: Sequence[float], tau_m: float, tau_ext: float) -> tuple[float, float, float, float]:
        """ẋ of eqs. (1)-(2) with friction and gravity, in floats (for integrators that couple
        the joint to another body, e.g. ``fjmpc_lab.engine.contact``).

        Written apart from ``joint_accelerations`` (division by M and B, the friction summed
        first): through it the collision runs would move by ~1e-15 in the state."""
        p = self.params
        q, dq, th, dth = x
        tau = p.K * (th - q)
        friction = p.d_theta * dth + (self.coulomb * math.tanh(dth / V_S) if self.coulomb else 0.0)
        ddq = (tau - p.d_q * dq - (p.mgl * math.sin(q) if p.mgl else 0.0) + tau_ext) / p.M
        return dq, ddq, dth, (tau_m - tau - friction) / p.B

    def dissipation(self, x: np.ndarray) -> np.ndarray:
        """Power the friction takes from the joint [W] at a state (or rows of states)."""
        p = self.params
        x = np.asarray(x)
        dq, dth = x[..., 1], x[..., 3]
        return p.d_q * dq**2 + p.d_theta * dth**2 + self.coulomb * dth * np.tanh(dth / V_S)

    def energy(self, x: np.ndarray) -> np.ndarray:
        """Total mechanical energy [J] of a state (or of rows of states)."""
        p = self.params
        x = np.asarray(x)
        q, dq, th, dth = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        return 0.5 * p.M * dq**2 + 0.5 * p.B * dth**2 + 0.5 * p.K * (th - q) ** 2 + p.mgl * (1.0 - np.cos(q))


class PlantBatch:
    """The true plants of many runs, stepped together: state x is (4, runs), one column a run.

    The same models as ``Plant``: the exact ZOH of ``continuous_model`` for the linear joint,
    RK4 of ``joint_accelerations`` on arrays with gravity or Coulomb friction.

    Args:
        plants: each run's true joint.
        coulomb: each run's motor Coulomb friction [N·m].
        tau_ext: the plants take τ_ext. False: they take τ_m only, the ZOH of [x; τ_m]
            (5 columns, ``E[:, :1]``), its products summed left to right even for one plant;
            the SP validity map's model, whose published map keeps its last bit so.
    """

    def __init__(self, plants: Sequence[JointParams], coulomb: Sequence[float], *, tau_ext: bool = True) -> None:
        tp = list(plants)
        n = len(tp)
        self.Ts = Ts = tp[0].Ts
        self.coulomb = _stack(list(coulomb))
        self.K = _stack([p.K for p in tp])
        # the exact ZOH of every distinct plant in one expm of the stack (scipy's expm takes each
        # matrix of a stack alone: the same bits as one by one): G[i, c] maps [x; τ_m; τ_ext][c] to x_i⁺
        distinct: dict[JointParams, int] = {}
        where = np.array([distinct.setdefault(p, len(distinct)) for p in tp])
        models = [continuous_model(p) for p in distinct]
        inputs = slice(None) if tau_ext else slice(0, 1)
        Ad, Bd = zoh(np.stack([A for A, _ in models]), np.stack([E[:, inputs] for _, E in models]), Ts)
        phi = np.concatenate([Ad, Bd], axis=2)  # rows of [A_d | B_d]
        self.tau_ext = tau_ext
        self.G = np.ascontiguousarray(phi[where].transpose(1, 2, 0))  # (4, 6 or 5, n)
        #: one plant for every run: one matrix product
        self.G1 = phi[0] if len(distinct) == 1 and tau_ext else None
        cols = self.G.shape[1]
        self._xu, self._prod = np.empty((cols, n)), np.empty((4, cols, n))  # [x; τ_m; τ_ext] and the products
        self.linear = np.array([not p.mgl for p in tp]) & (self.coulomb == 0.0)
        self.rk4 = np.flatnonzero(~self.linear)
        if self.rk4.size:
            s = self.rk4
            self.rk = (
                self.K[s],
                _stack([tp[i].d_q for i in s]),
                _stack([tp[i].d_theta for i in s]),
                _stack([tp[i].mgl for i in s]),
                self.coulomb[s],
                1.0 / _stack([tp[i].M for i in s]),
                1.0 / _stack([tp[i].B for i in s]),
            )

    def step(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None) -> np.ndarray:
        """Every run's plant over one period: the ZOH as ``Plant._zoh`` (the same six products, summed
        left to right), RK4 as ``Plant._rk4_friction``; x (4, runs), τ_m u and τ_ext w (runs,) [N·m]
        (w unread without ``tau_ext``)."""
        xu, prod = self._xu, self._prod
        xu[:4] = x
        xu[4] = u
        if self.tau_ext:
            xu[5] = w
        out = self.G1 @ xu if self.G1 is not None else np.multiply(self.G, xu, out=prod).sum(axis=1)
        if self.rk4.size:
            s = self.rk4
            acc = joint_accelerations(*self.rk, u[s], 0.0 if w is None else w[s], np.sin, np.tanh)
            out[:, s] = np.stack(rk4_joint(acc, x[:, s], self.Ts / SUBSTEPS, SUBSTEPS))
        return out


def _stack(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=float)

"""The pendulum strike on the arm's last link: the single joint's ``PendulumImpact`` on n joints.

Geometry (the arm's plane is the plane its joints turn in: x-z for the shipped URDFs, whose
axes are all y):

* **Where it strikes.** A point P on the last link, at distance ``point`` [m] from the last
  joint along the link (the unit direction d of its URDF cylinder, −z in the shipped arms);
  by default the link's far end (``arm_urdf.Segment.tip``: 0.15 m on arm-3, 0.35 m on arm-2).
* **Contact normal.** n = a × d in the world (a the last joint's axis): in the arm's plane,
  perpendicular to the link, the way the last joint turns positive (so that, as on the single
  joint, the strike pushes the last joint's angle up: ∂(nᵀP)/∂q_n = r > 0). Hanging at q = 0
  on the shipped arms, n = −x: the bob moves horizontally along −x when it meets the link.
* **The pendulum.** Mass m_p on an arm l_p, pulled aside by φ₀ in a plane parallel to the
  arm's and released; it hangs from a pivot l_p above the strike point (beside the arm's
  plane, offset along the axis so that its rod passes the link, as the lab draws it) and meets
  the link at the bottom of its swing with speed v_p = √(2·g·l_p·(1 − cos φ₀)), moving along n.
  Its path there is horizontal: square on to the link when the last link hangs near vertical
  (the lab's strike on an arm at rest); elsewhere the pulse still acts along the link's
  normal n, as if the pendulum had been hung to meet the link square on.

Impulse (``pulse``, the prescribed form, as ``PendulumImpact`` on the single joint): the arm,
free during the short contact (springs and drives change little in a few ms), has at P the
effective mass m_eff = 1/(wᵀ M(q*)⁻¹ w) along n, with w = J(q*)ᵀ n the lever of n on the
joints (J the point's translational Jacobian, Pinocchio's) at the strike's configuration q*
(the state of the period in which the contact begins). The restitution law of two bodies
gives the linear impulse P = (1 + e)·m_p·m_eff/(m_p + m_eff)·v_p [N·s], the formula of
``PendulumImpact.impulse`` with J_p → m_p and M → m_eff (on one link struck at r = l_p,
m_eff = M/l_p² and r·P is the single joint's angular impulse: the same number). The force
along n is a half-sine of length ``contact`` carrying P; per control period k it enters as its
mean F̄_k over [t_k, t_k + Ts), so Σ F̄_k·Ts = P exactly, and the joints receive

    τ_ext,k = J(q_k)ᵀ n(q_k) · F̄_k  [N·m],

the lever w(q_k) of the period's start held over the period, as the drive holds τ_m (over a
1 ms period of a link turning at a few rad/s it changes by ~1e-3 of itself). The projected
impulse, Σ w_kᵀ·τ_ext,k·Ts/|w|² summed, is then P to that order.

``collision`` (``ArmStrike(form="collision")``, ``ArmCollision``): the pendulum is a body, as
``engine/contact.py`` on the single joint. Let go at t_release = t_impact − T(φ₀) (its swing
time), it hangs from a pivot fixed then at O = P(q_r) + l_p·ẑ (q_r the arm's configuration at
release; ẑ up) and swings in the vertical plane through O along h, the horizontal part of −n(q_r)
(+x on an arm hanging at q = 0): the bob is at B(φ) = O + l_p·(sin φ·h − cos φ·ẑ), φ = 0 hanging,
so it would meet P(q_r) at t_impact. The contact normal is n* = n(q_r), fixed in the world with
the pivot, and the penetration δ = n*ᵀ(B(φ) − P(q)) [m] (> 0: in contact). While δ > 0 the
Hunt-Crossley force F = k·δ^1.5·(1 + χ·δ̇/δ̇_in) ≥ 0 with Flores' χ = 8(1 − e)/(5e) (as the
single joint's) acts along n* on the link, τ_ext = −F·∂δ/∂q = J(q)ᵀn*·F, and on the pendulum,
J_p·φ̈ = −m_p·g·l_p·sin φ − F·∂δ/∂φ. With e = 1, F = dU/dδ, U = k·δ^2.5/2.5, and the energy of
arm, pendulum and U is conserved. From release until it leaves the link (then it is caught)
arm and pendulum are integrated together by RK4 in ``substeps`` sub-steps a period (40: the
elastic strike's energy then holds to 2e-8, 8e-7 with 20), except
in a period that cannot reach contact (the gap at its start more than twice what the bob and
the point can close in it): then the arm takes its own step and the pendulum its RK4 alone.
The force it exerts depends on the arm's motion and on the controller; P above does not apply.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjmpc_lab.engine.disturbances import G, PendulumImpact
from fjmpc_lab.errors import ParameterError

FORMS = ("pulse", "collision")  #: the strike's forms: the prescribed pulse, the pendulum a body


@dataclass(frozen=True)
class ArmStrike:
    """A pendulum released against the arm's last link (module docstring).

    Attributes:
        pendulum: the single joint's pendulum (m_p, l_p, φ₀, e, t_impact, contact) [SI].
        point: distance of the strike point from the last joint along the last link [m]
            (None: the link's far end).
    """

    pendulum: PendulumImpact = field(default_factory=PendulumImpact)
    point: float | None = None
    form: str = "pulse"

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ParameterError("strike_form", " or ".join(FORMS), self.form)
        if not isinstance(self.pendulum, PendulumImpact):
            raise ParameterError("pendulum", "a PendulumImpact", type(self.pendulum).__name__)
        object.__setattr__(self, "point", checked_point(self.point, "point"))

    def describe(self) -> str:
        """One line for a run's header."""
        body = " (the pendulum a body)" if self.form == "collision" else ""
        return f"pendulum strike on the last link at t = {self.pendulum.t_impact:g} s{body}"

    def in_loop(self, realism: Any = None) -> bool:
        """True for ``collision``: the pendulum's force depends on the arm's motion."""
        return self.form == "collision"

    @property
    def t_impact(self) -> float:
        """When the bob meets the link [s]."""
        return self.pendulum.t_impact

    @property
    def speed(self) -> float:
        """The bob's speed at the bottom of its swing, v_p = √(2 g l_p (1 − cos φ₀)) [m/s]."""
        p = self.pendulum
        return math.sqrt(2.0 * G * p.l_p * (1.0 - math.cos(p.release_angle)))

    def released_at(self, t: float) -> ArmStrike:
        """This strike with its pendulum let go at t [s] (it meets the link one swing time later)."""
        return dataclasses.replace(self, pendulum=self.pendulum.released_at(t))

    def impulse(self, m_eff: float) -> float:
        """The linear impulse along n on an arm of effective mass ``m_eff`` [kg] at the point [N·s]."""
        p = self.pendulum
        return (1.0 + p.restitution) * p.m_p * m_eff / (p.m_p + m_eff) * self.speed

    def mean_force(self, t: np.ndarray | float, Ts: float, P: float) -> np.ndarray:
        """The half-sine's mean force over each period [t, t + Ts) carrying the impulse P [N]."""
        p = self.pendulum
        t = np.asarray(t, dtype=float)

        def cumulative(s: np.ndarray) -> np.ndarray:
            phase = np.clip((s - p.t_impact) / p.contact, 0.0, 1.0)
            return 0.5 * P * (1.0 - np.cos(math.pi * phase))

        return (cumulative(t + Ts) - cumulative(t)) / Ts  # type: ignore[no-any-return]

    def periods(self, Ts: float) -> tuple[int, int]:
        """The periods k0 ≤ k < k1 that may carry the pulse (a period more on either side: rounding)."""
        p = self.pendulum
        k0 = max(0, int(math.floor(p.t_impact / Ts)) - 1)
        return k0, int(math.ceil((p.t_impact + p.contact) / Ts)) + 1

    def on(self, arm: Any) -> StrikeOnArm:
        """This strike on ``arm`` (an ``Arm`` or ``FastArm``): ``StrikeOnArm`` (pulse) or ``ArmCollision``."""
        return ArmCollision(self, arm) if self.form == "collision" else StrikeOnArm(self, arm)


def checked_point(point: Any, name: str) -> float | None:
    """A point's distance along the last link [m], in (0, 10] (None stays None); else ParameterError ``name``.
    (Whether it lies on the link is ``on_last_link``'s, once the arm is known.)"""
    if point is None:
        return None
    ok = isinstance(point, (int, float)) and not isinstance(point, bool) and math.isfinite(point)
    if not (ok and 0.0 < point <= 10.0):
        raise ParameterError(name, "a distance in (0, 10] m along the last link", point)
    return float(point)


def on_last_link(urdf: Any, point: float | None, name: str = "point") -> float:
    """The strike point's distance from the last joint [m]: ``point``, or the last link's far end
    if None, checked to lie on the link (``ParameterError`` named ``name`` otherwise); a URDF
    that gives the last link no length takes any ``point`` and needs one."""
    from fjmpc_lab.engine.arm_urdf import chain

    length = float(np.linalg.norm(chain(urdf)[-1].tip))
    if length <= 0.0:
        if point is None:
            raise ParameterError(name, "a strike point on the last link (its URDF has no length)", point)
        return float(point)
    if point is None:
        return length
    if not 0.0 < point <= length * (1.0 + 1e-12):
        raise ParameterError(name, f"a distance in (0, {length:g}] m, on the last link", point)
    return float(point)


class StrikeOnArm:
    """One run's strike: ``tau_ext(x, t)`` per period; P and q* are fixed at the first period of contact.

    Attributes:
        strike: the ``ArmStrike``; P: the linear impulse [N·s] (None before contact);
        m_eff: the effective mass at the point along n [kg] at q*; q_strike: q* [rad].
        received: Σ τ_ext,k·Ts so far, per joint [N·m·s].
    """

    def __init__(self, strike: ArmStrike, arm: Any) -> None:
        self.strike = strike
        self.P: float | None = None
        self.m_eff: float | None = None
        self.q_strike: np.ndarray | None = None
        self._kin: tuple[Any, ...] | None = None
        self.received = np.zeros(arm.n)
        self._arm = arm
        self._setup(arm)

    def _setup(self, arm: Any) -> None:
        import pinocchio as pin

        from fjmpc_lab.engine.arm_fast import _axis
        from fjmpc_lab.engine.arm_urdf import chain

        model = arm.model
        jid = model.njoints - 1  # the serial chain's last joint
        seg = chain(arm.params.urdf)[-1]
        norm = float(np.linalg.norm(seg.centre))
        d = seg.centre / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
        r = on_last_link(arm.params.urdf, self.strike.point)
        a = _axis(model.joints[jid])
        normal = np.cross(a, d)
        if float(np.linalg.norm(normal)) < 1e-9:
            raise ParameterError("urdf", "a last link not along its joint's axis (the strike's normal)", "parallel")
        self.r = r
        self._kin = (pin, model, model.createData(), jid, r * d, normal / np.linalg.norm(normal))

    def point(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The strike point [m] and the normal n in the arm's base frame at q [rad]."""
        pin, model, data, jid, p_local, n_local = self._kin  # type: ignore[misc]
        pin.forwardKinematics(model, data, np.asarray(q, dtype=float))
        M = data.oMi[jid]
        return M.translation + M.rotation @ p_local, M.rotation @ n_local

    def lever(self, q: np.ndarray) -> np.ndarray:
        """w = J(q)ᵀ n(q): the joint torques of a unit force along n at the point [N·m/N = m]."""
        return self.jacobian(q).T @ self.point(q)[1]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J(q): the strike point's translational Jacobian in the base frame [m/rad] (3, n)."""
        pin, model, data, jid, p_local, n_local = self._kin  # type: ignore[misc]
        q = np.asarray(q, dtype=float)
        pin.forwardKinematics(model, data, q)  # (data.oMi at q: the joint's rotation below)
        J6 = np.asarray(pin.computeJointJacobian(model, data, q, jid)).reshape(
            6, -1
        )  # [v; ω] of the joint's origin, in its frame
        # the point's velocity in the joint's frame v + ω × p; its component along n
        Jp = J6[:3] - _skew(p_local) @ J6[3:]
        return np.asarray(data.oMi[jid].rotation @ Jp, dtype=float)

    def effective_mass(self, arm: Any, q: np.ndarray) -> float:
        """m_eff = 1/(wᵀ M(q)⁻¹ w) [kg] at q."""
        w = self.lever(q)
        return float(1.0 / (w @ np.linalg.solve(arm.mass_matrix(np.asarray(q, float)), w)))

    def periods(self, Ts: float) -> tuple[int, int]:
        """The periods k0 ≤ k < k1 this strike may act in (the loop runs them in Python)."""
        return self.strike.periods(Ts)

    def tau_ext(self, x: np.ndarray, t: float, Ts: float, arm: Any | None = None) -> np.ndarray | None:
        """τ_ext of the period [t, t + Ts) from the state x at t [N·m] (n,), None while nothing acts."""
        arm = self._arm if arm is None else arm
        n = arm.n
        F = float(self.strike.mean_force(t, Ts, 1.0))  # per newton-second of impulse
        if F == 0.0:
            return None
        q = np.asarray(x[:n], dtype=float)
        if self.P is None:  # the first period of contact: the arm's effective mass here fixes P
            self.q_strike = q.copy()
            self.m_eff = self.effective_mass(arm, q)
            self.P = self.strike.impulse(self.m_eff)
        tau = self.lever(q) * (F * self.P)
        self.received += tau * Ts
        return tau

    def step(
        self, x: np.ndarray, tau_m: np.ndarray, t: float, Ts: float, arm: Any | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The arm's state one period later under this strike and the mean τ_ext over it (None:
        nothing acted); the loops call it in the strike's ``periods``."""
        arm = self._arm if arm is None else arm
        ext = self.tau_ext(x, t, Ts, arm)
        return arm.step(x, tau_m, ext), ext


HOLD, SWING, CAUGHT = 0, 1, 2  #: the pendulum's phases (as ``engine.contact``'s)


class ArmCollision(StrikeOnArm):
    """The pendulum of ``strike`` as a body striking ``arm`` (module docstring, ``collision``).

    ``step(x, τ_m, t, Ts)`` advances arm and pendulum by one period; ``periods`` are those from
    release until the pendulum is caught. Attributes: phi, dphi [rad, rad/s], phase, t_release [s],
    pivot (3,) and normal n* (3,) in the base frame (set at release), received Σ τ_ext·Ts [N·m·s].
    """

    def __init__(self, strike: ArmStrike, arm: Any, substeps: int = 40) -> None:
        super().__init__(strike, arm)
        p = strike.pendulum
        self.substeps = substeps
        self.phi, self.dphi, self.phase = p.release_angle, 0.0, HOLD
        self.t_release = p.t_impact - p.swing_time
        self.J_p = p.m_p * p.l_p**2
        from fjmpc_lab.engine.contact import E_MIN

        e = max(p.restitution, E_MIN)
        self.chi = 8.0 * (1.0 - e) / (5.0 * e)
        self.pivot: np.ndarray | None = None
        self.normal: np.ndarray | None = None
        self.h = np.array([1.0, 0.0, 0.0])
        self._v_in = 0.0
        self._touched = False
        self.k_caught: int | None = None

    def periods(self, Ts: float) -> tuple[int, int]:
        """From the release's period until the pendulum is caught (the loop runs them in Python)."""
        k0 = max(0, int(math.floor(self.t_release / Ts + 1e-9)))
        return k0, (self.k_caught if self.k_caught is not None else 2**62)

    def release(self, q: np.ndarray) -> None:
        """Let go with the arm at q [rad]: the pivot and n* fixed from there."""
        l_p = self.strike.pendulum.l_p
        P, n = self.point(q)
        h = -n.copy()
        h[2] = 0.0
        norm = float(np.linalg.norm(h))
        self.h = h / norm if norm > 1e-6 else np.array([1.0, 0.0, 0.0])
        self.normal = n
        self.pivot = P + np.array([0.0, 0.0, l_p])
        self.phase = SWING

    def bob(self, phi: float) -> np.ndarray:
        """The bob's position B(φ) [m] in the base frame."""
        assert self.pivot is not None
        l_p = self.strike.pendulum.l_p
        return self.pivot + l_p * (math.sin(phi) * self.h - math.cos(phi) * np.array([0.0, 0.0, 1.0]))

    def gap(self, q: np.ndarray, phi: float) -> float:
        """Penetration δ = n*ᵀ(B(φ) − P(q)) [m] (negative: apart)."""
        assert self.normal is not None
        return float(self.normal @ (self.bob(phi) - self.point(q)[0]))

    def force(self, delta: float, ddelta: float, touched: bool | None = None) -> float:
        """The contact force F [N] at penetration δ [m] and its rate δ̇ [m/s] (0 while apart)."""
        if delta <= 0.0:
            return 0.0
        touched = self._touched if touched is None else touched
        v_in = self._v_in if touched else max(ddelta, 1e-9)
        return max(0.0, self.strike.pendulum.contact_stiffness * delta**1.5 * (1.0 + self.chi * ddelta / v_in))

    def derivative(self, arm: Any, s: np.ndarray, tau_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(ẋ of arm and pendulum, τ_ext, F) at s = (x, φ, φ̇) with τ_m held."""
        assert self.normal is not None
        p = self.strike.pendulum
        n = arm.n
        x, phi, dphi = s[: 4 * n], float(s[4 * n]), float(s[4 * n + 1])
        q, dq = x[:n], x[n : 2 * n]
        J = self.jacobian(q)
        w = J.T @ self.normal  # ∂(n*ᵀP)/∂q
        dB = p.l_p * (math.cos(phi) * self.h + math.sin(phi) * np.array([0.0, 0.0, 1.0]))  # ∂B/∂φ
        delta = float(self.normal @ (self.bob(phi) - self.point(q)[0]))
        ddelta = float(self.normal @ dB) * dphi - float(w @ dq)
        F = self.force(delta, ddelta)
        tau_ext = w * F
        ddphi = (-p.m_p * G * p.l_p * math.sin(phi) - F * float(self.normal @ dB)) / self.J_p
        return np.concatenate((arm.derivative(x, tau_m, tau_ext), [dphi, ddphi])), tau_ext, F

    def energy(self, arm: Any, x: np.ndarray) -> float:
        """Energy of arm, pendulum and contact [J] (the arm's from ``arm.energy``)."""
        p = self.strike.pendulum
        pend = 0.5 * self.J_p * self.dphi**2 + p.m_p * G * p.l_p * (1.0 - math.cos(self.phi))
        U = 0.0
        if self.phase == SWING:
            delta = self.gap(x[: arm.n], self.phi)
            U = p.contact_stiffness * delta**2.5 / 2.5 if delta > 0.0 else 0.0
        return float(arm.energy(np.asarray(x, float))) + pend + U

    def step(
        self, x: np.ndarray, tau_m: np.ndarray, t: float, Ts: float, arm: Any | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The arm's state one period later and the mean τ_ext over it (None: nothing acted)."""
        arm = self._arm if arm is None else arm
        n = arm.n
        if self.phase == HOLD and t >= self.t_release - 1e-9:
            self.release(np.asarray(x[:n], float))
        if self.phase != SWING:
            return arm.step(x, tau_m), None
        p = self.strike.pendulum
        h = Ts / self.substeps
        q, dq = np.asarray(x[:n], float), np.asarray(x[n : 2 * n], float)
        delta = self.gap(q, self.phi)
        reach = Ts * (
            2.0 * self.strike.speed + 2.0 * p.l_p * abs(self.dphi) + 2.0 * float(np.abs(self.lever(q) @ dq)) + 0.5
        )
        if delta < -2.0 * reach:  # apart for the whole period: the arm's own step, the pendulum alone
            for _ in range(self.substeps):
                self.phi, self.dphi = _pendulum_rk4(self.phi, self.dphi, h, G / p.l_p)
            return arm.step(x, tau_m), None
        s = np.concatenate((np.asarray(x, float), [self.phi, self.dphi]))
        impulse, linear = np.zeros(n), 0.0
        for _ in range(self.substeps):
            k1, e1, f1 = self.derivative(arm, s, tau_m)
            k2, e2, f2 = self.derivative(arm, s + 0.5 * h * k1, tau_m)
            k3, e3, f3 = self.derivative(arm, s + 0.5 * h * k2, tau_m)
            k4, e4, f4 = self.derivative(arm, s + h * k3, tau_m)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            impulse += (h / 6.0) * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
            linear += (h / 6.0) * (f1 + 2.0 * f2 + 2.0 * f3 + f4)
            self.phi, self.dphi = float(s[4 * n]), float(s[4 * n + 1])
            d = self.gap(s[:n], self.phi)
            if d > 0.0 and not self._touched:
                self._touched = True
                dB = p.l_p * (math.cos(self.phi) * self.h + math.sin(self.phi) * np.array([0.0, 0.0, 1.0]))
                assert self.normal is not None
                v = float(self.normal @ dB) * self.dphi - float(self.lever(s[:n]) @ s[n : 2 * n])
                self._v_in = max(v, 1e-9)
            elif d <= 0.0 and self._touched and self.phase == SWING:
                self.phase = CAUGHT  # it left the link: caught (the rest of the period without it)
                self.k_caught = int(round(t / Ts)) + 1
        tau = impulse / Ts
        self.received += impulse
        if self._touched:
            if self.P is None:  # the period of first touch: the arm's configuration and effective mass there
                self.q_strike = q.copy()
                self.m_eff = self.effective_mass(arm, q)
            self.P = float(self.P or 0.0) + linear  # the linear impulse along n* so far [N·s]
        return s[: 4 * n], (tau if np.any(impulse) else None)


def _pendulum_rk4(phi: float, dphi: float, h: float, g_l: float) -> tuple[float, float]:
    """One RK4 step of φ̈ = −(g/l_p)·sin φ."""
    k1p, k1v = dphi, -g_l * math.sin(phi)
    k2p, k2v = dphi + 0.5 * h * k1v, -g_l * math.sin(phi + 0.5 * h * k1p)
    k3p, k3v = dphi + 0.5 * h * k2v, -g_l * math.sin(phi + 0.5 * h * k2p)
    k4p, k4v = dphi + h * k3v, -g_l * math.sin(phi + h * k3p)
    return (
        phi + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p),
        dphi + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
    )


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


__all__ = ["CAUGHT", "HOLD", "SWING", "ArmCollision", "ArmStrike", "StrikeOnArm"]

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

``collision`` (a body with Hunt-Crossley contact, as ``engine/contact.py`` on the single joint)
is not built on the arm: the arm has the prescribed pulse only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjmpc_lab.engine.disturbances import G, PendulumImpact
from fjmpc_lab.errors import ParameterError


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

    def __post_init__(self) -> None:
        if not isinstance(self.pendulum, PendulumImpact):
            raise ParameterError("pendulum", "a PendulumImpact", type(self.pendulum).__name__)
        if self.point is not None:
            v = self.point
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not (ok and 0.0 < v <= 10.0):
                raise ParameterError("point", "a distance in (0, 10] m along the last link", self.point)
            object.__setattr__(self, "point", float(v))

    def describe(self) -> str:
        """One line for a run's header."""
        return f"pendulum strike on the last link at t = {self.pendulum.t_impact:g} s"

    def in_loop(self, realism: Any) -> bool:
        """False: the pulse is prescribed (the arm has no collision form)."""
        return False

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
        """This strike on ``arm`` (an ``Arm`` or ``FastArm``): its kinematics, its impulse fixed at contact."""
        return StrikeOnArm(self, arm)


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
        from fjmpc_lab.session.arm_urdf import chain

        model = arm.model
        jid = model.njoints - 1  # the serial chain's last joint
        seg = chain(arm.params.urdf)[-1]
        norm = float(np.linalg.norm(seg.centre))
        d = seg.centre / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
        r = float(np.linalg.norm(seg.tip)) if self.strike.point is None else float(self.strike.point)
        if r <= 0.0:
            raise ParameterError("point", "a strike point on the last link (its URDF has no length)", r)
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
        pin, model, data, jid, p_local, n_local = self._kin  # type: ignore[misc]
        q = np.asarray(q, dtype=float)
        J6 = np.asarray(pin.computeJointJacobian(model, data, q, jid)).reshape(
            6, -1
        )  # [v; ω] of the joint's origin, in its frame
        # the point's velocity in the joint's frame v + ω × p; its component along n
        Jp = J6[:3] - _skew(p_local) @ J6[3:]
        return np.asarray(n_local @ Jp, dtype=float)

    def effective_mass(self, arm: Any, q: np.ndarray) -> float:
        """m_eff = 1/(wᵀ M(q)⁻¹ w) [kg] at q."""
        w = self.lever(q)
        return float(1.0 / (w @ np.linalg.solve(arm.mass_matrix(np.asarray(q, float)), w)))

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


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


__all__ = ["ArmStrike", "StrikeOnArm"]

"""The pendulum-like impact on the link (paper Fig. 3 and Fig. 9).

A pendulum of mass ``m_p`` on an arm of length ``l_p``, pulled aside by ``release_angle``
and released, swings down and strikes the link. It arrives with kinetic energy
E = m_p·g·l_p·(1 − cos φ₀) and, in a collision with restitution e, hands the link the
angular impulse H = (1 + e)·J_p·M/(J_p + M)·ω_p (J_p = m_p·l_p², ω_p = √(2E/J_p)), the
link taken as free during the short contact (the spring's torque changes little in a few ms).
The contact force is a half-sine pulse of length ``contact`` carrying that impulse, so every
controller receives the same torque τ_ext(t). Per control step the pulse enters as its mean
over the step, which keeps the impulse exact under the zero-order hold.

With ``Realism(impact="collision")`` the same pendulum is instead simulated as a body that
swings into the link through a stiff contact of stiffness ``contact_stiffness``
(``fjmpc_lab.engine.contact``); ``contact`` and the impulse above then play no part.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.special import ellipk

from fjmpc_lab.engine.specs import SPECS, check_number

G = 9.81  # [m/s²]

# checked by their SPECS
_FIELDS = ("m_p", "l_p", "release_angle", "restitution", "t_impact", "contact", "contact_stiffness")


class Disturbance(Protocol):
    """What acts on the link from outside: a pendulum, a push, a wall (``fjmpc_lab.engine.environment``)."""

    def in_loop(self, realism: Any) -> bool:
        """Whether its torque depends on the link's motion under ``realism`` (then the joint is
        stepped with it through a contact stepper, not fed ``torque``)."""
        ...

    def torque(self, t: np.ndarray, Ts: float, M: float) -> np.ndarray:
        """The prescribed mean external torque over each step [t_k, t_k + Ts) [N·m]."""
        ...


@dataclass(frozen=True)
class PendulumImpact:
    """A pendulum released against the link; ``torque(t_k, Ts)`` is τ_ext per step [N·m].

    Attributes:
        m_p: pendulum mass [kg]; l_p: its arm [m], also the radius at which it strikes the link.
        release_angle: φ₀ it is pulled aside by [rad]; restitution: e of the collision.
        t_impact: when it reaches the link [s]; contact: length of the torque pulse [s].
        contact_stiffness: k of the collision model's contact force k·δ^1.5 [N/m^1.5].
    """

    m_p: float = 1.0
    l_p: float = 0.5
    release_angle: float = 0.6
    restitution: float = 0.5
    t_impact: float = 0.5
    contact: float = 0.01
    contact_stiffness: float = 1e6

    def __post_init__(self) -> None:
        for name in _FIELDS:
            object.__setattr__(self, name, check_number(name, getattr(self, name), SPECS[name]))

    def describe(self) -> str:
        """One line for a run's header."""
        return f"pendulum impact at t = {self.t_impact:g} s"

    def in_loop(self, realism: Any) -> bool:
        """True with ``Realism(impact="collision")``: the pendulum is a body (``fjmpc_lab.engine.contact``)."""
        return bool(realism.impact == "collision")

    @property
    def swing_time(self) -> float:
        """Time from rest at φ₀ to hanging (φ = 0) [s]: T = K(sin²(φ₀/2))/√(g/l_p), K the complete
        elliptic integral of the first kind (the exact period of the pendulum, not the small-angle one)."""
        return float(ellipk(math.sin(self.release_angle / 2.0) ** 2)) / math.sqrt(G / self.l_p)

    def released_at(self, t: float) -> PendulumImpact:
        """This pendulum let go at t [s]: it strikes the link one ``swing_time`` later."""
        return dataclasses.replace(self, t_impact=t + self.swing_time)

    @property
    def energy(self) -> float:
        """Kinetic energy of the pendulum when it reaches the link [J]."""
        return self.m_p * G * self.l_p * (1.0 - math.cos(self.release_angle))

    def impulse(self, M: float) -> float:
        """Angular impulse handed to a free link of inertia M [kg·m²], in [N·m·s]."""
        J_p = self.m_p * self.l_p**2
        omega_p = math.sqrt(2.0 * self.energy / J_p)
        return (1.0 + self.restitution) * J_p * M / (J_p + M) * omega_p

    def torque(self, t: np.ndarray, Ts: float, M: float) -> np.ndarray:
        """Mean external torque over each step [t_k, t_k + Ts) [N·m]."""
        H, T = self.impulse(M), self.contact

        # ∫ H·π/(2T)·sin(π(s − t_i)/T) ds from the start of the contact = H/2·(1 − cos(...)).
        def cumulative(s: np.ndarray) -> np.ndarray:
            phase = np.clip((s - self.t_impact) / T, 0.0, 1.0)
            return 0.5 * H * (1.0 - np.cos(math.pi * phase))

        return (cumulative(t + Ts) - cumulative(t)) / Ts

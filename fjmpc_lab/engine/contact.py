"""The pendulum impact as a collision of two bodies (``Realism(impact="collision")``).

The pendulum of ``PendulumImpact`` (mass m_p on an arm l_p, inertia J_p = m_p·l_p² about its
pivot, gravity) is a body with its own state φ, φ̇ (φ = 0 hanging). Geometry: hanging, its
bob touches the link's arm at radius l_p from the joint axis when q = 0; for the small
angles of a strike both points move along the same tangent, the bob by −l_p·φ, the link's
point by l_p·q, so the penetration is δ = −l_p·(φ + q) [m]. Released from rest at φ₀, the
bob reaches δ = 0 after the swing time T(φ₀) = K(sin²(φ₀/2))/√(g/l_p) (K the complete
elliptic integral of the first kind; ``PendulumImpact.swing_time``); it is released at
t_impact − T(φ₀) (at once if that is before the start), so it strikes at t_impact if the
link is at q = 0 then.

Contact, only while δ > 0: the Hunt–Crossley force F = k·δ^1.5·(1 + χ·δ̇/δ̇_in), F ≥ 0
(the bodies push, never pull), δ̇_in the approach speed at first touch, with the damping
factor χ = 8(1 − e)/(5e) of Flores et al. (2011), which returns the restitution e over the
whole range, rather than Hunt and Crossley's χ = 3(1 − e)/2, exact only near e = 1 (here,
with e = 0.5, it hands the link the impulse of e ≈ 0.66). Below e ≈ 0.2 the clamp F ≥ 0
takes over and the strike is more elastic than e; e is taken as at least ``E_MIN``. The
link receives τ_ext = l_p·F and the pendulum l_p·F (both push their angle up:
∂δ/∂q = ∂δ/∂φ = −l_p). With e = 1 the force is k·δ^1.5 = dU/dδ, U = k·δ^2.5/2.5, and the
energy of joint plus pendulum plus U is conserved; with e < 1 the damping takes the rest.
The pendulum is caught as soon as it leaves the link (one strike, as in Fig. 9).

From release until it is caught, joint and pendulum are integrated together by RK4 with
``substeps`` sub-steps per period (20 by default: 50 µs at 1 kHz, about 260 over the
13 ms contact of the default pendulum at k = 1e6 N/m^1.5); before and after, the joint steps on its own
(``Plant.step``). The energy the pendulum brings, m_p·g·l_p·(1 − cos φ₀), is the same for
every controller; the force it exerts is not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from fjmpc_lab.engine.disturbances import G, PendulumImpact
from fjmpc_lab.engine.plant import Plant

HOLD, SWING, CAUGHT = 0, 1, 2  #: the pendulum's phases
E_MIN = 0.05  #: least restitution of the damping factor χ = 8(1 − e)/(5e) (finite)


class Contact(Protocol):
    """Steps the joint together with what it touches (the pendulum's body, a wall)."""

    source: Any  #: the disturbance it was made for
    plant: Plant  #: the joint's plant (replaced when the controller's joint changes)

    def step(self, x: tuple[float, ...], tau_m: float, t: float) -> tuple[tuple[float, ...], float]:
        """Joint state after one period from x at t [s] with τ_m [N·m] held, and the mean
        external torque on the link over the period [N·m]."""
        ...


class Collision:
    """The pendulum of ``impact`` as a body; ``step`` advances joint and pendulum by Ts.

    Attributes:
        phi, dphi: the pendulum's angle [rad] and rate [rad/s].
        phase: HOLD (before release), SWING (released, before it is caught), CAUGHT.
        t_release: when it is let go [s].
    """

    def __init__(self, impact: PendulumImpact, plant: Plant, substeps: int = 20) -> None:
        self.impact, self.plant, self.substeps = impact, plant, substeps
        self.source = impact
        self.phi, self.dphi = impact.release_angle, 0.0
        self.phase = HOLD
        self.t_release = impact.t_impact - impact.swing_time
        self.J_p = impact.m_p * impact.l_p**2  # [kg·m²]
        e = max(impact.restitution, E_MIN)
        self.chi = 8.0 * (1.0 - e) / (5.0 * e)  # damping factor of the contact
        self._v_in = 0.0  # approach speed δ̇ at first touch [m/s]
        self._touched = False

    def gap(self, q: float) -> float:
        """Penetration δ = −l_p(φ + q) [m] (negative: apart)."""
        return -self.impact.l_p * (self.phi + q)

    def force(self, delta: float, ddelta: float) -> float:
        """Contact force F [N] at penetration δ [m] and its rate δ̇ [m/s]."""
        if delta <= 0.0:
            return 0.0
        v_in = self._v_in if self._touched else max(ddelta, 1e-9)
        return max(0.0, self.impact.contact_stiffness * delta**1.5 * (1.0 + self.chi * ddelta / v_in))

    def energy(self, x: Sequence[float]) -> float:
        """Energy of joint, pendulum and contact spring [J] (the joint's from ``Plant.energy``)."""
        p = self.impact
        delta = self.gap(float(x[0]))
        U = p.contact_stiffness * delta**2.5 / 2.5 if delta > 0.0 and self.phase == SWING else 0.0
        pend = 0.5 * self.J_p * self.dphi**2 + p.m_p * G * p.l_p * (1.0 - math.cos(self.phi))
        return float(self.plant.energy(np.asarray(x, dtype=float))) + pend + U

    def step(self, x: tuple[float, ...], tau_m: float, t: float) -> tuple[tuple[float, ...], float]:
        """Joint state after one period from x at time t [s] with τ_m [N·m] held, and the
        mean contact torque on the link over the period [N·m]."""
        # (within 1 ns: a pendulum ``released_at(t)`` goes at t, t_impact − T rounding either way)
        if self.phase == HOLD and t >= self.t_release - 1e-9:
            self.phase = SWING
        if self.phase != SWING:
            return self.plant.step(x, tau_m, 0.0), 0.0
        plant, p = self.plant, self.impact
        f_joint = plant.derivative
        l_p, J_p, mgl_p = p.l_p, self.J_p, p.m_p * G * p.l_p
        h = plant.params.Ts / self.substeps

        def f(s: tuple[float, ...]) -> tuple[tuple[float, ...], float]:
            q, dq, th, dth, phi, dphi = s
            tau_ext = l_p * self.force(-l_p * (phi + q), -l_p * (dphi + dq))
            dx = f_joint((q, dq, th, dth), tau_m, tau_ext)
            return (*dx, dphi, (tau_ext - mgl_p * math.sin(phi)) / J_p), tau_ext

        s = (*x, self.phi, self.dphi)
        impulse = 0.0
        for _ in range(self.substeps):
            k1, e1 = f(s)
            k2, e2 = f(tuple(a + 0.5 * h * b for a, b in zip(s, k1, strict=True)))
            k3, e3 = f(tuple(a + 0.5 * h * b for a, b in zip(s, k2, strict=True)))
            k4, e4 = f(tuple(a + h * b for a, b in zip(s, k3, strict=True)))
            s = tuple(
                a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
            )
            impulse += h / 6.0 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
            self.phi, self.dphi = s[4], s[5]
            delta = self.gap(s[0])
            if delta > 0.0 and not self._touched:
                self._touched, self._v_in = True, max(-l_p * (s[5] + s[1]), 1e-9)
            elif delta <= 0.0 and self._touched:
                self.phase = CAUGHT  # it has left the link
                rest = plant.params.Ts - h * (_ + 1)
                x4 = s[:4]
                if rest > 0.0:  # the rest of the period without the pendulum, at the same sub-step
                    x4 = self._joint_only(x4, tau_m, h, round(rest / h))
                return x4, impulse / plant.params.Ts
        return s[:4], impulse / plant.params.Ts

    def _joint_only(self, x: tuple[float, ...], tau_m: float, h: float, n: int) -> tuple[float, ...]:
        f = self.plant.derivative
        for _ in range(n):
            k1 = f(x, tau_m, 0.0)
            k2 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k1, strict=True)), tau_m, 0.0)
            k3 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k2, strict=True)), tau_m, 0.0)
            k4 = f(tuple(a + h * b for a, b in zip(x, k3, strict=True)), tau_m, 0.0)
            x = tuple(
                a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
            )
        return x


__all__ = ["CAUGHT", "HOLD", "SWING", "Collision", "Contact"]

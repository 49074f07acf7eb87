"""A link that bends: one structural mode beyond the link encoder (``plant.link_mode``).

The paper's model takes the link as rigid. A real link carrying a load (the paper's pendulum-like
load, Fig. 3) has bending modes, and the joint's encoder and torque sensor sit at its hub. Here
the link inertia M is split into a hub M_h = (1 − ρ)M, rigid with the encoder, and a load
M_t = ρM beyond a torsional spring k_s with damper d_s (angles q of the hub, q_t of the load):

    M_h q̈   = K(θ − q) − d_q q̇ + k_s(q_t − q) + d_s(q̇_t − q̇)
    M_t q̈_t = −k_s(q_t − q) − d_s(q̇_t − q̇) − mgl·sin q_t + τ_ext
    B θ̈     = τ_m − K(θ − q) − d_θ θ̇ − (motor friction)

with k_s = M_t ω_s², d_s = 2ζ_s M_t ω_s, ω_s = 2π f_s: f_s and ζ_s are the load's mode with the
hub held (the figure a tap test on a clamped link gives). The external torque and gravity act
on the load: the paper's load is where external forces are exerted (Fig. 3). As f_s → ∞ the
link is rigid again (M_h + M_t = M). The controllers do not know the mode; they measure the
hub. The load's state (q_t, q̇_t) is kept by the plant between steps (``Plant.tip``), not part
of x; it starts at the hub's when the plant is made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fjmpc_lab.engine.friction import GearFriction


@dataclass(frozen=True)
class FlexLink:
    """The split of M [kg·m²] for a mode f_s [Hz], share ρ of M beyond it and damping ratio ζ_s."""

    M: float
    f_s: float
    share: float
    zeta: float

    @property
    def M_h(self) -> float:
        """The hub's inertia [kg·m²]."""
        return (1.0 - self.share) * self.M

    @property
    def M_t(self) -> float:
        """The load's inertia beyond the spring [kg·m²]."""
        return self.share * self.M

    @property
    def k_s(self) -> float:
        """The link's torsional stiffness [N·m/rad]."""
        return self.M_t * (2.0 * math.pi * self.f_s) ** 2

    @property
    def d_s(self) -> float:
        """Its damping [N·m·s/rad]."""
        return 2.0 * self.zeta * self.M_t * 2.0 * math.pi * self.f_s


Joint = tuple[float, float, float, float, float]  #: (K, B, d_q, d_θ, mgl) of the joint [SI]


def rk4_period(
    link: FlexLink,
    joint: Joint,
    x: tuple[float, ...],
    tip: tuple[float, float],
    tau_m: float,
    tau_ext: float,
    coulomb: tuple[float, float],
    h: float,
    n: int,
) -> tuple[tuple[float, float, float, float], tuple[float, float]]:
    """``n`` RK4 sub-steps of h [s] of hub, load and motor with the motor's smoothed Coulomb
    friction ``coulomb`` = (τ_c [N·m], v_s [rad/s]), τ_m and τ_ext [N·m] held.

    Returns the joint's (q, q̇, θ, θ̇) and the load's (q_t, q̇_t)."""
    K, B, d_q, d_th, mgl = joint
    tau_c, v_s = coulomb
    ks, ds, iMh, iMt, iB = link.k_s, link.d_s, 1.0 / link.M_h, 1.0 / link.M_t, 1.0 / B

    def f(s: list[float]) -> list[float]:
        q, dq, th, dth, qt, dqt = s
        spring = ks * (qt - q) + ds * (dqt - dq)
        tau = K * (th - q)
        return [
            dq,
            (tau - d_q * dq + spring) * iMh,
            dth,
            (tau_m - tau - d_th * dth - (tau_c * math.tanh(dth / v_s) if tau_c else 0.0)) * iB,
            dqt,
            (tau_ext - spring - (mgl * math.sin(qt) if mgl else 0.0)) * iMt,
        ]

    s = [*x, *tip]
    for _ in range(n):
        k1 = f(s)
        k2 = f([a + 0.5 * h * b for a, b in zip(s, k1, strict=True)])
        k3 = f([a + 0.5 * h * b for a, b in zip(s, k2, strict=True)])
        k4 = f([a + h * b for a, b in zip(s, k3, strict=True)])
        s = [a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)]
    return (s[0], s[1], s[2], s[3]), (s[4], s[5])


def lugre_period(
    link: FlexLink,
    joint: Joint,
    x: tuple[float, ...],
    tip: tuple[float, float],
    z: float,
    tau_m: float,
    tau_ext: float,
    friction: GearFriction,
    h: float,
    n: int,
) -> tuple[tuple[float, float, float, float], tuple[float, float], float]:
    """``n`` sub-steps of h [s] with the sticking gear, in ``Plant._lugre``'s semi-implicit
    scheme (z by its exact solution for the sub-step's θ̇, speeds explicit, positions by the
    mean speeds); returns (q, q̇, θ, θ̇), (q_t, q̇_t) and the bristle deflection z [rad]."""
    K, B, d_q, d_th, mgl = joint
    ks, ds, M_h, M_t = link.k_s, link.d_s, link.M_h, link.M_t
    bristles = friction.bristles
    q, dq, th, dth = x
    qt, dqt = tip
    for _ in range(n):
        tau = K * (th - q)
        z_new, gear = bristles(z, dth, tau, h)
        spring = ks * (qt - q) + ds * (dqt - dq)
        dq_new = dq + h * (tau - d_q * dq + spring) / M_h
        dqt_new = dqt + h * (tau_ext - spring - (mgl * math.sin(qt) if mgl else 0.0)) / M_t
        dth_new = dth + h * (tau_m - tau - d_th * dth - gear) / B
        q += 0.5 * h * (dq + dq_new)
        qt += 0.5 * h * (dqt + dqt_new)
        th += 0.5 * h * (dth + dth_new)
        dq, dqt, dth, z = dq_new, dqt_new, dth_new, z_new
    return (q, dq, th, dth), (qt, dqt), z


def energy(link: FlexLink, joint: Joint, x: tuple[float, ...], tip: tuple[float, float]) -> float:
    """Kinetic and elastic energy [J] of hub, load, motor, joint spring and link spring (and gravity)."""
    K, B, _, _, mgl = joint
    q, dq, th, dth = x
    qt, dqt = tip
    return (
        0.5 * link.M_h * dq**2
        + 0.5 * link.M_t * dqt**2
        + 0.5 * B * dth**2
        + 0.5 * K * (th - q) ** 2
        + 0.5 * link.k_s * (qt - q) ** 2
        + mgl * (1.0 - math.cos(qt))
    )


__all__ = ["FlexLink", "energy", "lugre_period", "rk4_period"]

"""Gear friction that sticks: a LuGre-type model with a Stribeck curve and load dependence.

The plant's motor friction (``fjmpc_lab.engine.plant``) is τ_c·tanh(θ̇/v_s): a gear at rest
under a torque below τ_c creeps at v_s·artanh(τ/τ_c), a damper of τ_c/v_s = 200 N·m·s/rad,
never still. This module is the model of a gear that sticks (Canudas de Wit, Olsson, Åström
and Lischinsky, 1995, "A new model for control of systems with friction"; the paper's ref. [31],
Wolf and Iskandar 2018, extends it for a motor and harmonic drive), in link-referred units:

    ż = v − σ0 |v| z / g(v, τ),      τ_f = σ0 z + σ1 ż      (+ the plant's viscous d_θ θ̇)
    g(v, τ) = τ_c + (τ_s − τ_c) exp(−(v/v_st)²) + μ_L |τ|

v = θ̇ [rad/s], z the bristle deflection [rad], τ = K(θ − q) the joint torque the gear
transmits [N·m]. At rest the bristles act as a spring σ0: below the breakaway torque g(0, τ)
the motor is held, the bristles deflected by at most g/σ0 (under 0.9 of the breakaway the motor
comes to rest 9e-5 rad from where it started, three bristle deflections, and stays); above it
the gear slides with
τ_f → g(v, τ) sign(v), the Stribeck curve falling from τ_s + μ_L|τ| to τ_c + μ_L|τ|.

Values (``GearFriction()``), argued before any run of a controller with them:

- τ_c = 2 N·m, as the hardware preset's Coulomb level (its argument in ``realism``);
- τ_s = 1.5 τ_c = 3 N·m: the breakaway torque of a harmonic drive lies some 20-60 % above its
  running torque at low speed (the dip of the Stribeck curve), of the order of its load and
  temperature effects; 1.5 is the middle;
- v_st = 0.02 rad/s at the link (2 rad/s at a 100:1 motor): the Stribeck dip of a lubricated
  gear ends within a few motor revolutions per second;
- μ_L = 0.05: in a harmonic drive the tooth and wave-generator bearing friction grows with the
  torque it transmits; an efficiency of 75-85 % at the rated torque and low speed is a loss of
  15-25 % of the power, most of it speed-dependent, leaving a load-proportional part of a few
  per cent of |τ| (5 N·m at the chirp's 95 N·m: the "tens of N·m" of a worn or cold gear are
  2-5× that);
- σ0 = 1e5 N·m/rad: a bristle deflection at breakaway of g/σ0 = 3e-5 rad, a few counts of a
  20-bit encoder (6 µrad), the microradians a gear yields before it slips;
- σ1 = 2√(σ0 B) = 489 N·m·s/rad for the paper's B = 0.598 kg·m²: the bristles critically
  damped on the motor inertia (LuGre's usual choice, so the stuck motor does not ring at
  √(σ0/B)/2π = 65 Hz).

The plant takes it with ``plant.stiction = true`` (``Realism.gear_friction``: τ_c = the
plant's ``plant.coulomb``, τ_s = 1.5 τ_c, the other values above), keeping z itself between
steps (``Plant._lugre``); single runs only: batches and sweeps (``PlantBatch``) and the
pendulum collision (``contact``) have no bristle state and refuse it in one line. Off by
default. Whether the hardware preset should gain it: by the argument above yes, a real gear
sticks; it does not yet, because the preset's impact is the collision, which cannot carry it,
and the preset's Fig. 9 would otherwise change model halfway. Until then
``--realism hardware --set impact=pulse plant.stiction=true`` is the sticking joint.

``step`` integrates the motor with this friction over one control period; z's equation is
stiff while sliding (σ0|v|/g reaches 2e5 s⁻¹ at 4 rad/s), so each sub-step updates z by its
exact solution for the sub-step's v, then v by the friction of that z (semi-implicit,
first order in the sub-step, checked against scipy's Radau in tests/test_stiction.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fjmpc_lab.errors import ParameterError


@dataclass(frozen=True)
class GearFriction:
    """The LuGre-type gear friction of the module docstring (link-referred SI units)."""

    tau_c: float = 2.0  #: Coulomb level at no load [N·m]
    tau_s: float = 3.0  #: breakaway level at no load [N·m]
    v_st: float = 0.02  #: Stribeck velocity [rad/s]
    mu_load: float = 0.05  #: growth of both levels with |τ| [N·m per N·m]
    sigma0: float = 1e5  #: bristle stiffness [N·m/rad]
    sigma1: float = 489.0  #: bristle damping [N·m·s/rad]

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("tau_c", 0.0, 1e3),
            ("tau_s", 0.0, 1e3),
            ("v_st", 1e-6, 10.0),
            ("mu_load", 0.0, 1.0),
            ("sigma0", 1.0, 1e9),
            ("sigma1", 0.0, 1e6),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ParameterError(f"friction.{name}", f"a number in [{lo:g}, {hi:g}]", v)
        if self.tau_s < self.tau_c:
            raise ParameterError("friction.tau_s", f"a number ≥ tau_c = {self.tau_c:g} N·m", self.tau_s)

    def level(self, v: float, tau: float) -> float:
        """g(v, τ) [N·m]: the sliding friction at speed v [rad/s] under the joint torque τ [N·m]."""
        return self.tau_c + (self.tau_s - self.tau_c) * math.exp(-((v / self.v_st) ** 2)) + self.mu_load * abs(tau)

    def breakaway(self, tau: float = 0.0) -> float:
        """The torque [N·m] above which a gear at rest under the joint torque τ slips: g(0, τ)."""
        return self.level(0.0, tau)

    def rates(self, z: float, v: float, tau: float) -> tuple[float, float]:
        """(ż [rad/s], τ_f [N·m]) of the bristle deflection z [rad] at speed v under τ."""
        zdot = v - self.sigma0 * abs(v) * z / self.level(v, tau)
        return zdot, self.sigma0 * z + self.sigma1 * zdot

    def bristles(self, z: float, v: float, tau: float, h: float) -> tuple[float, float]:
        """The bristle deflection z [rad] after h [s] at the speed v [rad/s] held, under the joint
        torque τ [N·m], by its exact solution of ż = v − a z (a = σ0|v|/g), and the friction
        [N·m] of that z: σ0 z⁺ + σ1 (z⁺ − z)/h."""
        a = self.sigma0 * abs(v) / self.level(v, tau)
        if a * h > 1e-12:
            z_ss = v / a
            z_new = z_ss + (z - z_ss) * math.exp(-a * h)
        else:  # at rest the bristles take the motion, undamped by slip
            z_new = z + v * h
        return z_new, self.sigma0 * z_new + self.sigma1 * (z_new - z) / h

    def step(
        self, th: float, dth: float, z: float, drive: float, tau: float, B: float, h: float, substeps: int
    ) -> tuple[float, float, float]:
        """The motor (θ [rad], θ̇ [rad/s], z [rad]) after ``substeps`` sub-steps of h [s] under the
        net torque ``drive`` [N·m] (τ_m − τ − d_θ θ̇, friction excluded, held) on the motor inertia B.

        Each sub-step: z by its exact solution of ż = v − a z with v held (a = σ0|v|/g), then θ̇
        by the friction σ0 z⁺ + σ1 (z⁺ − z)/h, then θ by the mean speed."""
        for _ in range(substeps):
            z_new, friction = self.bristles(z, dth, tau, h)
            dth_new = dth + h * (drive - friction) / B
            th += 0.5 * h * (dth + dth_new)
            dth, z = dth_new, z_new
        return th, dth, z


__all__ = ["GearFriction"]

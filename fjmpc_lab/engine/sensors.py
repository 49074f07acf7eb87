"""What the controller measures: the measurement y = (q, q̇, θ, θ̇, τ, τ̇) of a true state.

Every controller's ``compute`` takes y, never the plant's state. ``ideal_measurement``
is the ideal sensor: the true state with τ = K(θ − q), τ̇ = K(θ̇ − q̇), K the true plant's
stiffness (a torque sensor measures the torque the spring carries, whatever the model's K).

``Sensors`` is the measurement chain of a real joint, stepped once per period:

* encoders (``encoder_bits`` > 0): q and θ rounded to multiples of 2π/2^bits. Both
  resolutions are given at the link side: the link encoder sits on the link, the motor
  encoder on the motor shaft before the gear, its counts divided by the gear ratio, so one
  figure describes both. Velocities are then backward differences of the counts over Ts,
  as a drive without tachometers forms them; with exact encoders they are exact.
* the joint torque sensor: τ + offset + white noise of std ``tau_noise``, drawn from a
  ``numpy.random.Generator`` seeded with ``seed`` (the same seed, the same noise).
* the torque sensor's bandwidth (``tau_cutoff`` f_τ > 0): the spring's torque through a
  first-order low-pass, sampled: τ_f,k = b·τ_f,k−1 + (1 − b)·τ_k, b = exp(−2π f_τ Ts), before
  offset and noise (the amplifier filters the bridge; its converter adds the noise).
* τ̇: "exact" (K(θ̇ − q̇) of the true plant), "difference" ((τ_k − τ_{k−1})/Ts of the
  measured τ) or "filtered": that difference through a first-order low-pass with cutoff
  f_c, discretised exactly. The difference d_k is the mean slope over [t_{k−1}, t_k]; held
  over that interval, the low-pass ẏ = ω_c(d − y) ends it at y_k = a·y_{k−1} + (1 − a)·d_k,
  a = exp(−ω_c·Ts), ω_c = 2π f_c.

* the link position from the motor side (``q_from = "torque"``, a joint without a link
  encoder fine enough for control): q = θ_m − τ_m/K̂, q̇ = θ̇_m − τ̇_m/K̂ of the measured motor
  position, torque and rate, K̂ the model's stiffness (the controllers' ``K_model``).

The computation delay (``delay`` periods between the measurement and the torque computed
from it) is the Runner's: it holds the commands, not the measurements.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fjmpc_lab.engine.realism import Realism

Measurement = tuple[float, float, float, float, float, float]  #: (q, q̇, θ, θ̇, τ, τ̇)


def ideal_measurement(x: Sequence[float] | np.ndarray, K: float) -> Measurement:
    """The ideal sensor's y for the state x = (q, q̇, θ, θ̇) of a joint of stiffness K [N·m/rad]."""
    q, dq, th, dth = (float(v) for v in x[:4])
    return (q, dq, th, dth, K * (th - q), K * (dth - dq))


class Sensors:
    """The measurement chain of ``realism`` on a joint of true stiffness K, period Ts.

    ``measure(x, noise)`` gives y for the true state x of this step; ``noise`` is the step's
    standard-normal draw (``draw(n)`` gives a block of them, one per step, in order).
    """

    def __init__(
        self, realism: Realism, K: float, Ts: float, x0: Sequence[float], K_model: float | None = None
    ) -> None:
        self.K, self.Ts = K, Ts
        self.K_model = K if K_model is None else K_model
        self.b = math.exp(-2.0 * math.pi * realism.tau_cutoff * Ts) if realism.tau_cutoff else 0.0
        self.q_from_torque = realism.q_from == "torque"
        self.res = 2.0 * math.pi / 2**realism.encoder_bits if realism.encoder_bits else 0.0
        self.tau_noise, self.tau_offset = realism.tau_noise, realism.tau_offset
        self.dtau = realism.dtau
        self.a = math.exp(-2.0 * math.pi * realism.dtau_cutoff * Ts)
        self.rng = np.random.default_rng(realism.seed)
        # the previous step's counts, measured τ and filtered rate, as if the chain had run
        # along x0's velocities before (a chain switched on in a moving joint reads its rates)
        q, dq, th, dth = (float(v) for v in x0[:4])
        self._q, self._th = self._count(q - dq * Ts), self._count(th - dth * Ts)
        self._tau = K * ((th - dth * Ts) - (q - dq * Ts)) + self.tau_offset
        self._dtau_f = K * (dth - dq)
        self._tau_f = K * (th - q)  # the sensor's low-pass, at rest on x0's torque

    def _count(self, angle: float) -> float:
        return round(angle / self.res) * self.res if self.res else angle

    def draw(self, n: int) -> list[float]:
        """The next n standard-normal draws of the noise generator (zeros without noise)."""
        return self.rng.standard_normal(n).tolist() if self.tau_noise else [0.0] * n

    def measure(self, x: Sequence[float], noise: float) -> Measurement:
        """y for the true state x = (q, q̇, θ, θ̇) of this step."""
        q, dq, th, dth = x
        K, Ts = self.K, self.Ts
        if self.res:
            qm, thm = self._count(q), self._count(th)
            dqm, dthm = (qm - self._q) / Ts, (thm - self._th) / Ts
            self._q, self._th = qm, thm
        else:
            qm, dqm, thm, dthm = q, dq, th, dth
        tau = K * (th - q)
        if self.b:
            tau = self._tau_f = self.b * self._tau_f + (1.0 - self.b) * tau
        tau += self.tau_offset + self.tau_noise * noise
        if self.dtau == "exact":
            dtau = K * (dth - dq)
        else:
            d = (tau - self._tau) / Ts
            if self.dtau == "filtered":
                d = self._dtau_f = self.a * self._dtau_f + (1.0 - self.a) * d
            dtau = d
        self._tau = tau
        if self.q_from_torque:
            qm, dqm = thm - tau / self.K_model, dthm - dtau / self.K_model
        return (qm, dqm, thm, dthm, tau, dtau)


__all__ = ["Measurement", "Sensors", "ideal_measurement"]

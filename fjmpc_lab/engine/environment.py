"""What the link meets besides the pendulum: a known push, and a wall to press against.

Both serve the interaction experiment of Sec. IV-C: how stiff the link feels to its
environment under each controller (``fjmpc_lab.analysis.interaction``).

``Push``: a known external torque τ_ext on the link, τ₀ from t_on to t_off, as the mean over
each control period (so the impulse is exact under the zero-order hold, as for the pulse of
``PendulumImpact``). At rest under a steady push the link yields by Δq = τ₀/K_perceived.

``Wall``: a rigid stop at q_wall with its own stiffness k_wall and damping d_wall (a
Kelvin–Voigt contact, the linear form of the pendulum's Hunt–Crossley force): with the
penetration δ = s·(q − q_wall) > 0, s = sign(q_wall) (the link starts free at q = 0 and the
wall stands on the side of q_wall), it pushes back with F = k_wall·δ + d_wall·δ̇, clamped at
F ≥ 0 (a wall pushes, never pulls), so τ_ext = −s·F. The link and the wall are integrated
together by RK4 with ``substeps`` sub-steps per period (20: 50 µs at 1 kHz, about 60 per
half period of the stiffest contact, k_wall = 1e6 N·m/rad on M = 1 kg·m²), the force's
switches on and off located within a sub-step (``WallContact``), whenever the link is in
contact at the start or at the end of the contact-free exact step; otherwise the joint
steps on its own (``Plant.step``). A touch and release inside one period is missed;
at |q̇| ≤ 8 rad/s (the safety stop) a contact lasts at least half a period of √(k_wall/M).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from fjmpc_lab.engine.plant import Plant
from fjmpc_lab.engine.specs import SPECS, check_number
from fjmpc_lab.errors import ParameterError

__all__ = ["Push", "Wall", "WallContact"]


def _checked(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        object.__setattr__(obj, f.name, check_number(f.name, getattr(obj, f.name), SPECS[f.name]))


@dataclass(frozen=True)
class Push:
    """A known external torque on the link: ``tau_push`` [N·m] from ``t_push`` to ``t_release`` [s]."""

    tau_push: float = 10.0
    t_push: float = 0.5
    t_release: float = 3600.0

    def __post_init__(self) -> None:
        _checked(self)
        if self.t_release <= self.t_push:
            raise ParameterError("t_release", f"a time after t_push = {self.t_push:g} s", self.t_release)

    def describe(self) -> str:
        """One line for a run's header."""
        return f"a push of {self.tau_push:g} N·m on the link from t = {self.t_push:g} s"

    def in_loop(self, realism: object) -> bool:
        """Whether the link's motion changes the torque (no: it is prescribed)."""
        return False

    def torque(self, t: np.ndarray, Ts: float, M: float) -> np.ndarray:
        """Mean external torque over each step [t_k, t_k + Ts) [N·m]."""
        on = np.clip(np.minimum(t + Ts, self.t_release) - np.maximum(t, self.t_push), 0.0, Ts)
        return self.tau_push * on / Ts


@dataclass(frozen=True)
class Wall:
    """A wall at ``q_wall`` [rad] (≠ 0) with stiffness ``k_wall`` [N·m/rad] and damping ``d_wall`` [N·m·s/rad]."""

    q_wall: float = 0.2
    k_wall: float = 1e4
    d_wall: float = 10.0

    def __post_init__(self) -> None:
        _checked(self)
        if self.q_wall == 0.0:
            raise ParameterError("q_wall", "a non-zero angle: the link starts free at q = 0", self.q_wall)

    @property
    def side(self) -> float:
        """+1: the wall stops motion towards +q; −1: towards −q."""
        return math.copysign(1.0, self.q_wall)

    def describe(self) -> str:
        """One line for a run's header."""
        return f"a wall at q = {self.q_wall:g} rad (k_wall {self.k_wall:g} N·m/rad, d_wall {self.d_wall:g} N·m·s/rad)"

    def in_loop(self, realism: object) -> bool:
        """Whether the link's motion changes the torque (yes: the wall's force depends on q, q̇)."""
        return True

    def torque_at(self, q: float, dq: float) -> float:
        """The wall's torque on the link at q [rad], q̇ [rad/s] [N·m] (0 while apart)."""
        s = self.side
        delta = s * (q - self.q_wall)
        if delta <= 0.0:
            return 0.0
        return -s * max(0.0, self.k_wall * delta + self.d_wall * s * dq)

    def torque(self, t: np.ndarray, Ts: float, M: float) -> np.ndarray:
        """None prescribed (zeros): the wall's torque comes from the link's motion (``WallContact``)."""
        return np.zeros(len(t))

    def contact(self, plant: Plant) -> WallContact:
        """The stepper of the link against this wall."""
        return WallContact(self, plant)


class WallContact:
    """Steps the joint against ``wall``: ``step`` as ``Collision.step``.

    The contact force switches on at δ = 0 with a jump (d_wall·δ̇: Kelvin–Voigt damping) and
    off where k·δ + d·δ̇ reaches 0, so an RK4 sub-step across a switch would be first-order
    accurate. Each sub-step runs in one mode (apart, or in contact with the unclamped force,
    smooth); where its end is in the other mode, the switch is found by bisection (to
    2⁻⁴⁰ of the sub-step) and the rest of the sub-step runs in the new mode.
    """

    def __init__(self, wall: Wall, plant: Plant, substeps: int = 20) -> None:
        self.source, self.plant, self.substeps = wall, plant, substeps

    def _pressing(self, y: Sequence[float]) -> bool:
        w = self.source
        s = w.side
        delta = s * (y[0] - w.q_wall)
        return delta > 0.0 and w.k_wall * delta + w.d_wall * s * y[1] > 0.0

    def _rk4(self, y: tuple[float, ...], h: float, tau_m: float, on: bool) -> tuple[tuple[float, ...], float]:
        """One RK4 step of length h in one mode; the state and the wall's impulse over it [N·m·s]."""
        w, f_joint = self.source, self.plant.derivative
        qw, k, d = w.q_wall, w.k_wall, w.d_wall

        def f(x: Sequence[float]) -> tuple[tuple[float, ...], float]:
            e = -(k * (x[0] - qw) + d * x[1]) if on else 0.0  # −s·(k·δ + d·δ̇), s² = 1
            return f_joint(x, tau_m, e), e

        k1, e1 = f(y)
        k2, e2 = f(tuple(a + 0.5 * h * b for a, b in zip(y, k1, strict=True)))
        k3, e3 = f(tuple(a + 0.5 * h * b for a, b in zip(y, k2, strict=True)))
        k4, e4 = f(tuple(a + h * b for a, b in zip(y, k3, strict=True)))
        y = tuple(
            a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)
        )
        return y, h / 6.0 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)

    def step(self, x: tuple[float, ...], tau_m: float, t: float) -> tuple[tuple[float, ...], float]:
        """Joint state after one period from x with τ_m [N·m] held, and the mean wall torque [N·m]."""
        wall, plant = self.source, self.plant
        free = plant.step(x, tau_m, 0.0)
        s, qw = wall.side, wall.q_wall
        if s * (x[0] - qw) <= 0.0 and s * (free[0] - qw) <= 0.0:
            return free, 0.0
        h = plant.params.Ts / self.substeps
        y, impulse = tuple(x), 0.0
        for _ in range(self.substeps):
            on = self._pressing(y)
            y1, j = self._rk4(y, h, tau_m, on)
            if self._pressing(y1) != on:  # a switch inside: find it, then the rest in the other mode
                lo, hi = 0.0, h
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    if self._pressing(self._rk4(y, mid, tau_m, on)[0]) == on:
                        lo = mid
                    else:
                        hi = mid
                y_s, j = self._rk4(y, hi, tau_m, on)
                y1, j2 = self._rk4(y_s, h - hi, tau_m, not on)
                j += j2
            y, impulse = y1, impulse + j
        return y, impulse / plant.params.Ts

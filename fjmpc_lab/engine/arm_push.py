"""A known push on the arm's last link: the single joint's ``Push`` on n joints.

The push is a force F = τ_push/r [N] at a point P of the last link, r [m] from the last joint
(the pendulum strike's point and normal n, ``arm_strike``; by default the link's far end), along
n. The last joint then receives τ_push, as the single joint does, and the joints together

    τ_ext,k = J(q_k)ᵀ n(q_k) · F̄_k  [N·m],

F̄_k the push's mean over the period [t_k, t_k + Ts) (``Push.torque``: the impulse is exact under
the zero-order hold), the lever at the period's start held over it, as the strike's pulse. On one
link w = J ᵀn = r at every q, so τ_ext is the single joint's push exactly.

What it shows: under SP at rest (q̇ = 0, the torque loop's τ = τ_d, friction nil at θ̇ = 0) the
link law (10) leaves (M(q) + B_d)·ω_n²·(q − q_d) = τ_ext(q): the joints yield to the push with the
stiffness the law asks for, the matrix K_q(q) = (M(q) + B_d)·ω_n² (``ArmSPLaw``), coupled through
M(q) where the single joint's K_q is a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjmpc_lab.engine.arm_strike import StrikeOnArm, checked_point
from fjmpc_lab.engine.environment import Push
from fjmpc_lab.errors import ParameterError


@dataclass(frozen=True)
class ArmPush:
    """A known push on the last link (module docstring).

    Attributes:
        push: the single joint's ``Push``: τ_push [N·m] about the last joint, from t_push to t_release [s].
        point: its distance from the last joint along the last link [m] (None: the link's far end).
    """

    push: Push = field(default_factory=Push)
    point: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.push, Push):
            raise ParameterError("push", "a Push", type(self.push).__name__)
        object.__setattr__(self, "point", checked_point(self.point, "push_point"))

    def describe(self) -> str:
        """One line for a run's header."""
        return f"push of {self.push.tau_push:g} N·m about the last joint from t = {self.push.t_push:g} s"

    def in_loop(self, realism: Any = None) -> bool:
        """False: the force is prescribed (its lever follows q)."""
        return False

    def periods(self, Ts: float) -> tuple[int, int]:
        """The periods k0 ≤ k < k1 that may carry the push (a period more on either side: rounding)."""
        p = self.push
        k0 = max(0, int(math.floor(p.t_push / Ts)) - 1)
        return k0, int(math.ceil(p.t_release / Ts)) + 1

    def on(self, arm: Any, t0: float = 0.0) -> PushOnArm:
        """This push on ``arm`` (an ``Arm`` or ``FastArm``), its times counted from ``t0`` [s]
        (the lab's: a push from now on, at any hour of a session)."""
        return PushOnArm(self, arm, t0)


class PushOnArm(StrikeOnArm):
    """One run's push: ``tau_ext(x, t)`` per period, on the strike's point and lever.

    Attributes:
        strike: the ``ArmPush``; r: its point's distance from the last joint [m]; F: the force [N];
        t0: the time its times count from [s].
        received: Σ τ_ext,k·Ts so far, per joint [N·m·s].
    """

    def __init__(self, push: ArmPush, arm: Any, t0: float = 0.0) -> None:
        self.push, self.t0 = push.push, float(t0)
        super().__init__(push, arm)  # type: ignore[arg-type]  # (the point, its normal and lever: the strike's)
        self.F = self.push.tau_push / self.r

    def periods(self, Ts: float) -> tuple[int, int]:
        """The periods k0 ≤ k < k1 this push may act in (the loops run them in Python)."""
        k0, k1 = self.strike.periods(Ts)
        shift = round(self.t0 / Ts)
        return k0 + shift, k1 + shift

    def tau_ext(self, x: np.ndarray, t: float, Ts: float, arm: Any | None = None) -> np.ndarray | None:
        """τ_ext of the period [t, t + Ts) from the state x at t [N·m] (n,), None while nothing acts."""
        n = (self._arm if arm is None else arm).n
        about_last = float(self.push.torque(np.array([t - self.t0]), Ts, 1.0)[0])  # the period's mean τ_push [N·m]
        if about_last == 0.0:
            return None
        tau = self.lever(np.asarray(x[:n], dtype=float)) * (about_last / self.r)
        self.received += tau * Ts
        return tau

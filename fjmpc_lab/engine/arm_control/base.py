"""What every arm controller is: a name, a preview length, and ``compute`` once per period.

The measurement y is (6, n): rows q, q̇, θ, θ̇, τ, τ̇ [rad, rad/s, N·m, N·m/s], one column per
joint; the reference window r is (preview + 1, 4, n): r[j, :, i] = [q_d, q̇_d, q̈_d, q⃛_d] of joint i
at t_k + j·Ts. ``arm`` is anything with ``fjmpc_lab.engine.arm.Arm``'s methods and attributes
(n, K, B, d_theta, tau_max, params); ``gains`` is the single joint's ``Gains``, one set for
every joint (each joint's gains follow from it and that joint's own K_i, B_i, inertia).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, NamedTuple

import numpy as np

from fjmpc_lab.engine.controllers.base import STATUS_FALLBACK, STATUS_OK
from fjmpc_lab.engine.params import Gains

__all__ = ["STATUS_FALLBACK", "STATUS_OK", "ArmController", "ArmOutput", "home_inertia"]


class ArmOutput(NamedTuple):
    """One period's command per joint [N·m], its slow and fast parts [N·m], the time of its
    QPs [s] (their sum, 0 without a QP) and status (STATUS_FALLBACK if any joint's QP failed)."""

    tau_m: np.ndarray
    tau_m_slow: np.ndarray
    tau_m_fast: np.ndarray
    solve_s: float
    status: int


def home_inertia(arm: Any) -> np.ndarray:
    """M(q = 0) [kg·m²], n × n: the hanging arm, the configuration the constant per-joint gains
    and models are designed at (the arm rests there, and |M_ii| is largest there for a planar
    chain, so gains from it are the stiffest a joint needs)."""
    return np.asarray(arm.mass_matrix(np.zeros(arm.n)), dtype=float)


class ArmController(ABC):
    """A controller of an n-joint arm stepped at the arm's period Ts.

    Attributes:
        name: the name the CLI, the lab and the runner know it by (the joint's names).
        has_qp: it solves a QP each period (its ``solve_s`` is a metric).
        stateless: ``compute`` reads nothing an earlier period wrote (as the joint's
            ``Controller.stateless``); False for the MPCs that keep their model about q*.
        preview: reference rows beyond the current one that ``compute`` reads.
        arm, gains, n: what it was built for.
    """

    name: ClassVar[str]
    has_qp: ClassVar[bool] = False
    stateless: ClassVar[bool] = True
    preview: int = 0

    def __init__(self, arm: Any, gains: Gains) -> None:
        self.arm = arm
        self.gains = gains
        self.n: int = int(arm.n)
        self.tau_max = np.asarray(arm.tau_max, dtype=float)

    @abstractmethod
    def compute(self, y: np.ndarray, r: np.ndarray) -> ArmOutput:
        """Command for the measurement ``y`` (6, n) and reference window ``r`` (preview + 1, 4, n)."""

"""What every controller is: a name, a preview length, and ``compute`` once per step."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar, NamedTuple

import numpy as np

from fjmpc_lab.params import Gains, JointParams

STATUS_OK = 0  #: command computed as designed (QP solved, or no QP)
STATUS_FALLBACK = 1  #: the QP failed; a safe command within the limits was applied


#: the reference window handed to ``compute``: rows [q_d, q̇_d, q̈_d]
RefRows = np.ndarray | Sequence[Sequence[float]]


class ControlOutput(NamedTuple):
    """One step's command [N·m] with its slow and fast components, QP time [s] and status."""

    tau_m: float
    tau_m_slow: float
    tau_m_fast: float
    solve_s: float
    status: int


class Controller(ABC):
    """A joint controller stepped at the control period Ts of ``joint``.

    ``compute(x, r)`` takes the measured state x = (q, q̇, θ, θ̇) (any sequence) and the reference rows
    r[j] = [q_d, q̇_d, q̈_d] at t_k + j·Ts for j = 0..preview, and returns the command.
    """

    name: ClassVar[str]
    preview: int = 0

    def __init__(self, joint: JointParams, gains: Gains) -> None:
        self.joint = joint
        self.gains = gains

    @abstractmethod
    def compute(self, x: Sequence[float], r: RefRows) -> ControlOutput:
        """Command for the state ``x`` and reference window ``r`` (preview + 1 rows of 3)."""

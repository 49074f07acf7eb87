"""The drive: the motor torque τ_m [N·m] it holds over a period for a commanded τ_m,cmd.

The drive saturates at ±τ_max (the controller's joint's limit, the paper's ±100 N·m) and
outputs nothing for a NaN command (a failed computation must not move the joint). Its
friction is the plant's (motor-side Coulomb and viscous terms, ``fjmpc_lab.engine.plant``):
the drive adds none of its own. One run's loop calls ``drive_torque`` on floats, the loops
over many runs ``drive_torques`` on arrays; both give the same numbers.
"""

from __future__ import annotations

import numpy as np


def drive_torque(cmd: float, tau_max: float) -> float:
    """τ_m [N·m] for the command ``cmd`` [N·m]: ``cmd`` clipped to ±``tau_max``, 0 if NaN."""
    if -tau_max <= cmd <= tau_max:
        return cmd
    if cmd != cmd:  # NaN: the drive outputs nothing
        return 0.0
    return tau_max if cmd > 0 else -tau_max


def drive_torques(cmd: np.ndarray, tau_max: np.ndarray | float) -> np.ndarray:
    """``drive_torque`` of every run: ``cmd`` (runs,) [N·m], ``tau_max`` one per run or one for all."""
    tm = np.clip(cmd, -tau_max, tau_max)
    tm[cmd != cmd] = 0.0
    return tm


__all__ = ["DelayLine", "drive_torque", "drive_torques"]


class DelayLine:
    """The computation delay of many runs: the drive applies the command of ``delay[i]``
    periods ago (0 N·m before the first), or this period's where ``delay[i]`` is 0.

    Args:
        delay: each run's delay [periods]; steps: how many periods will be pushed.
    """

    def __init__(self, delay: np.ndarray, steps: int) -> None:
        self.delay = delay
        self._hist = np.zeros((steps, len(delay)))  # every period's drive output [N·m]
        self._cols = np.arange(len(delay))

    def __call__(self, k: int, c: np.ndarray) -> np.ndarray:
        """The torques [N·m] applied over period k, the drive having output ``c`` [N·m] at k."""
        d = self.delay
        self._hist[k] = c
        tm = np.where(k >= d, self._hist[np.maximum(k - d, 0), self._cols], 0.0)
        return np.where(d > 0, tm, c)

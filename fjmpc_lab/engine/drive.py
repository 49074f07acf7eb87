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


__all__ = ["drive_torque", "drive_torques"]

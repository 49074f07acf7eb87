"""One period of many closed-loop runs as arrays: the step that ``batch`` and ``runner_batch`` share.

A run's state is a column of x (4, runs) = [q; q̇; θ; θ̇] [rad, rad/s], or for a chain of
joints x (4, joints, runs), each of q, q̇, θ, θ̇ a vector per run (the law, the drive and the
plant then take and give (joints, runs) arrays; a run is outside the box if any joint is). ``Kernel.step``
takes the measurement y the loop made of it, and returns the law's outputs, the torque
τ_m the drive holds (``fjmpc_lab.engine.drive``, after an optional computation delay), the
plant's state one period later (``fjmpc_lab.engine.plant.PlantBatch``) and which runs left
the safety envelope's box (the loop then asks the envelope itself, which words the reason).

The SP validity map (``analysis.validity``) steps its grid through it too, with the SP
controller's array law and a ``PlantBatch`` without τ_ext.

``simulate.Runner`` steps one run on floats with the same pieces' float twins
(``drive_torque``, ``Plant.stepper``): for four states a numpy call costs more than the
arithmetic, and its 1 kHz loop spends ~5 µs a step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from fjmpc_lab.engine.drive import drive_torques
from fjmpc_lab.engine.plant import PlantBatch

Out = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # τ_m,cmd, slow, fast, QP time, status


def ideal_measurement(x: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, ...]:
    """What exact sensors read: (q, q̇, θ, θ̇, τ = K(θ − q), τ̇ = K(θ̇ − q̇)), K [N·m/rad] per run."""
    q, dq, th, dth = x
    return (q, dq, th, dth, K * (th - q), K * (dth - dq))


def log_rows(x: np.ndarray, out: Out, tm: np.ndarray) -> np.ndarray:
    """This period's log row of every run, (runs, columns of ``schema.LOG``)."""
    return np.column_stack([x[0], x[1], x[2], x[3], *out, tm])


class Kernel:
    """The law, the drive and the plant of runs stepped together.

    Args:
        law: the controllers' law on arrays (``batch.law_for``).
        plant: the runs' true plants.
        tau_max: each run's drive limit [N·m].
        dq_ok, defl_ok: the envelope's box, |q̇| [rad/s] and |θ − q| [rad] (per run or one).
    """

    def __init__(self, law: Any, plant: PlantBatch, tau_max: np.ndarray, dq_ok: Any, defl_ok: Any) -> None:
        self.law, self.plant, self.tau_max = law, plant, tau_max
        self.dq_ok, self.defl_ok = dq_ok, defl_ok

    def step(
        self,
        x: np.ndarray,
        y: tuple[np.ndarray, ...],
        r: np.ndarray,
        k: int,
        alive: np.ndarray,
        w: np.ndarray | None,
        hold: Callable[[int, np.ndarray], np.ndarray] | None = None,
    ) -> tuple[Out, np.ndarray, np.ndarray, np.ndarray]:
        """Period k: (the law's outputs, τ_m applied [N·m], x one period later, outside the box).

        ``r`` is the reference window, ``alive`` the runs whose command counts, ``w`` τ_ext
        [N·m] per run (None for plants without it), ``hold`` the computation delay (``DelayLine``) if any.
        """
        out = self.law.step(y, r, k, alive)
        tm = drive_torques(out[0], self.tau_max)
        if hold is not None:
            tm = hold(k, tm)
        x = self.plant.step(x, tm, w)
        q, dq, th = x[0], x[1], x[2]
        defl = th - q
        dq_ok, defl_ok = self.dq_ok, self.defl_ok
        outside = ~((-dq_ok < dq) & (dq < dq_ok) & (-defl_ok < defl) & (defl < defl_ok))
        if outside.ndim > 1:  # (joints, runs): a run is outside if any of its joints is
            outside = outside.any(axis=0)
        return out, tm, x, outside


__all__ = ["Kernel", "Out", "ideal_measurement", "log_rows"]

"""The logged columns of an arm's run: per-joint quantities, named ``<name>_<i>`` for joint i = 1 … n.

Quantity-major, as ``engine/schema.py`` is for the single joint: all joints of one quantity
side by side (q_1, q_2, q_3, dq_1, …), so ``columns[block]`` of one quantity is a (steps, n)
slice. SI units throughout.

* ``ARM_LOG``: the columns of ``ArmRunner``'s log, one row per control step k: the state x_k
  (q, q̇, θ, θ̇), the controller's ``ArmOutput`` for it, the torque τ_m the drive holds over
  [t_k, t_k + Ts) (τ_m,cmd clipped to each joint's ±τ_max), the QP time and status (one per step).
* ``ARM_CSV``: an ``ArmTrajectory``'s columns and its CSV file, in file order: t, the
  reference q_d, q̇_d, the state, τ = K(θ − q), τ_m,cmd, τ_m, τ_m,slow, τ_m,fast, τ_ext (a
  pendulum strike's, zero without one), the QP time and status (the single joint's CSV order
  without the measured columns: the arm's sensors are exact, what the controller measured is
  the state).
"""

from __future__ import annotations

from typing import NamedTuple


class Quantity(NamedTuple):
    """One logged quantity: name, unit, meaning, and whether it has one column per joint."""

    name: str
    unit: str
    description: str
    per_joint: bool = True


STATE: tuple[Quantity, ...] = (
    Quantity("q", "rad", "link position q_i"),
    Quantity("dq", "rad/s", "link velocity q̇_i"),
    Quantity("theta", "rad", "motor position θ_i (reflected through the gear)"),
    Quantity("dtheta", "rad/s", "motor velocity θ̇_i"),
)
COMMAND: tuple[Quantity, ...] = (
    Quantity("tau_m_cmd", "N·m", "commanded motor torque τ_m,cmd,i (before the drive's limit)"),
    Quantity("tau_m", "N·m", "applied motor torque τ_m,i (τ_m,cmd,i within ±τ_max,i)"),
    Quantity("tau_m_slow", "N·m", "slow component τ_m,slow,i of the command"),
    Quantity("tau_m_fast", "N·m", "fast component τ_m,fast,i of the command"),
)
QP: tuple[Quantity, ...] = (
    Quantity("qp_solve_s", "s", "wall time of the step's QPs, all joints (0 without a QP)", False),
    Quantity("qp_status", "", "0: computed as designed; 1: a QP failed, a safe command was applied", False),
)
ARM_LOG: tuple[Quantity, ...] = (*STATE, *COMMAND, *QP)
ARM_CSV: tuple[Quantity, ...] = (
    Quantity("t", "s", "time t_k = k·Ts", False),
    Quantity("q_d", "rad", "desired link position q_d,i"),
    Quantity("dq_d", "rad/s", "desired link velocity q̇_d,i"),
    *STATE,
    Quantity("tau", "N·m", "joint torque τ_i = K_i(θ_i − q_i)"),
    *COMMAND,
    Quantity("tau_ext", "N·m", "external torque τ_ext,i on joint i (a strike's J(q)ᵀn·F̄, mean over the step)"),
    *QP,
)


def columns(table: tuple[Quantity, ...], n: int) -> tuple[str, ...]:
    """The column names of ``table`` for n joints, in order (``q_1 … q_n`` for a per-joint one)."""
    return tuple(name for qty in table for name in _names(qty, n))


def blocks(table: tuple[Quantity, ...], n: int) -> dict[str, slice]:
    """Each quantity's columns in ``table`` for n joints, as a slice, by quantity name."""
    out, i = {}, 0
    for qty in table:
        w = n if qty.per_joint else 1
        out[qty.name] = slice(i, i + w)
        i += w
    return out


def units(table: tuple[Quantity, ...], n: int) -> dict[str, str]:
    """Each column's unit, by column name."""
    return {name: qty.unit for qty in table for name in _names(qty, n)}


def _names(qty: Quantity, n: int) -> list[str]:
    return [f"{qty.name}_{i + 1}" for i in range(n)] if qty.per_joint else [qty.name]


__all__ = ["ARM_CSV", "ARM_LOG", "COMMAND", "QP", "STATE", "Quantity", "blocks", "columns", "units"]

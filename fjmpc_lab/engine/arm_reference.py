"""Per-joint references for an arm of n joints: one of ``references.py``'s kinds on every joint.

Joint i follows q_d,i(t) = offset_i + r_i(t), r_i the single joint's reference of that kind
with joint i's own amplitude. ``evaluate(t)`` gives (len(t), 4, n) rows [q_d, q̇_d, q̈_d, q⃛_d]
[rad, rad/s, rad/s², rad/s³] per joint; ``window(t_k, rows)`` the controllers' preview from t_k.

Default amplitudes (``make_arm_reference`` with an ``arm``): the single joint's default on
every joint, scaled down until the reference's rigid inverse dynamics, motor inertia
included, τ_m ≈ (M(q_d) + B) q̈_d + C(q_d, q̇_d) q̇_d + g(q_d), stays within half of each
joint's τ_max along the whole reference: the other half is the controllers' room for the
springs' transients and for disturbances. The shipped arms keep the septic's 0.26 rad on every
joint (the shoulder needs ~8 N·m of its 100, mostly gravity); the chirp's 4 Hz end needs ~95 rad/s², which
the arm-3 shoulder (M ≈ 2 kg·m² summed over its row) cannot give within 50 N·m, so there it is scaled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fjmpc_lab.engine.references import REFERENCES, Reference, make_reference
from fjmpc_lab.engine.specs import SPECS, check_number
from fjmpc_lab.errors import ParameterError

#: the share of each joint's τ_max a default reference's rigid inverse dynamics may use
TORQUE_SHARE = 0.5
_GRID_S = 2e-3  # time grid on which a default amplitude is checked [s]


class _ArmModel(Protocol):  # what the amplitude fit needs of an arm (Arm or FastArm)
    n: int
    B: np.ndarray
    tau_max: np.ndarray

    def mass_matrix(self, q: np.ndarray) -> np.ndarray: ...
    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class ArmReference:
    """One reference per joint, all of one ``kind``, each shifted by its ``offset`` [rad].

    Attributes:
        kind: the name in ``references.REFERENCES`` (septic, chirp, step, sine, hold).
        joints: joint i's reference r_i (``references.Reference``), n of them.
        offset: joint i's q_d at r_i = 0 [rad] (the configuration the motion starts from).
    """

    kind: str
    joints: tuple[Reference, ...]
    offset: tuple[float, ...]

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joints)

    @property
    def duration(self) -> float:
        """The run length that shows every joint's whole reference [s]."""
        return max(float(j.duration) for j in self.joints)

    @property
    def final(self) -> tuple[float, ...] | None:
        """Each joint's final q_d of a step-like kind [rad] (None for the others)."""
        if self.joints[0].final is None:
            return None
        return tuple(o + float(j.final or 0.0) for o, j in zip(self.offset, self.joints, strict=True))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Rows [q_d, q̇_d, q̈_d, q⃛_d] of every joint at the times t [s], shape (len(t), 4, n)."""
        t = np.asarray(t, dtype=float)
        out = np.empty((len(t), 4, self.n))
        for i, (ref, off) in enumerate(zip(self.joints, self.offset, strict=True)):
            out[:, :, i] = ref.evaluate(t)
            out[:, 0, i] += off
        return out

    def window(self, t_k: float, rows: int, Ts: float = 1e-3) -> np.ndarray:
        """The preview from t_k: ``rows`` rows at t_k + j·Ts [s], j = 0 … rows − 1, shape (rows, 4, n)."""
        return self.evaluate(t_k + Ts * np.arange(rows))


def make_arm_reference(
    kind: str,
    n: int,
    *,
    amplitude: float | Sequence[float] | None = None,
    offset: float | Sequence[float] | None = None,
    arm: _ArmModel | None = None,
    **fields: Any,
) -> ArmReference:
    """The reference ``kind`` on each of n joints, checked.

    Args:
        kind: one of ``references.REFERENCES``.
        n: number of joints (1 … 12).
        amplitude: one value for every joint or n values [rad]; None: the kind's default,
            scaled to fit ``arm``'s torque limits if an arm is given (module docstring).
        offset: q_d of each joint at the reference's zero [rad] (one value or n; 0 by default).
        arm: the arm the default amplitudes are fitted to.
        fields: the kind's other fields (T, t0, f1, ...), the same on every joint.

    Raises:
        ParameterError: an unknown kind or field, a value out of its range, or the wrong count.
    """
    if not (isinstance(n, int) and 1 <= n <= 12):
        raise ParameterError("joints", "an integer in [1, 12]", n)
    if kind not in REFERENCES:
        raise ParameterError("reference", "one of " + ", ".join(REFERENCES), kind)
    if "amplitude" in fields:
        raise ParameterError(f"{kind}.amplitude", "given as amplitude= (one value or one per joint)", "a field")
    offsets = _per_joint("offset", 0.0 if offset is None else offset, n, SPECS["amplitude"])
    if amplitude is None:
        base = make_reference(kind, **fields)
        amps = (float(base.amplitude),) * n  # type: ignore[union-attr]
    else:
        amps = _per_joint("amplitude", amplitude, n, SPECS["amplitude"])
    ref = _build(kind, amps, offsets, fields)
    if amplitude is None and arm is not None:
        if arm.n != n:
            raise ParameterError("joints", f"the arm's {arm.n}", n)
        ref = _fit(ref, arm, fields)
    return ref


def _per_joint(name: str, value: Any, n: int, spec: Any) -> tuple[float, ...]:
    values = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value] * n
    if len(values) != n:
        raise ParameterError(name, f"one value or {n}, one per joint", len(values))
    return tuple(check_number(f"{name}[{i + 1}]", v, spec) for i, v in enumerate(values))


def _build(kind: str, amps: tuple[float, ...], offsets: tuple[float, ...], fields: dict[str, Any]) -> ArmReference:
    joints = tuple(make_reference(kind, amplitude=a, **fields) for a in amps)
    return ArmReference(kind, joints, offsets)


def _fit(ref: ArmReference, arm: _ArmModel, fields: dict[str, Any]) -> ArmReference:
    """``ref`` with its amplitudes scaled down until the inverse dynamics fit (module docstring)."""
    t = np.arange(0.0, ref.duration + _GRID_S, _GRID_S)
    limit = TORQUE_SHARE * np.asarray(arm.tau_max)
    for _ in range(8):  # gravity is not linear in the amplitude: shrink until it fits
        r = ref.evaluate(t)
        peak = np.zeros(ref.n)
        for k in range(len(t)):
            qd, dqd, ddqd = r[k, :3]
            tau = arm.mass_matrix(qd) @ ddqd + arm.B * ddqd + arm.bias(qd, dqd)
            np.maximum(peak, np.abs(tau), out=peak)
        scale = float(np.min(limit / np.maximum(peak, 1e-300)))
        if scale >= 1.0:
            return ref
        amps = tuple(0.95 * scale * float(j.amplitude) for j in ref.joints)  # type: ignore[attr-defined]
        ref = _build(ref.kind, amps, ref.offset, fields)
    return ref


def amplitudes(ref: ArmReference) -> tuple[float, ...]:
    """Each joint's amplitude [rad]."""
    return tuple(float(getattr(j, "amplitude", math.nan)) for j in ref.joints)


__all__ = ["TORQUE_SHARE", "ArmReference", "amplitudes", "make_arm_reference"]

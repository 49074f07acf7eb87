"""An arm run's settings from names and values, checked: what ``fjmpc-lab run/compare --robot``
and a sweep with ``robot = "arm-N"`` accept.

A setting is one of

* a joint's drive value (``K``, ``B``, ``tau_max``, ``d_theta``) or its reference's
  (``amplitude``, ``offset``): ``NAME=v`` for every joint, ``NAME=v1,v2,…`` one per joint, or
  ``NAME.i=v`` for joint i alone (1 … n);
* a field of the reference (``T``, ``t0``, ``f0``, ``f1``, ``frequency``), the same on every joint;
* a controller gain (a ``Gains`` field: ``N_C``, ``omega_n``, …), one set for every joint;
* a field of the pendulum strike (``m_p``, ``l_p``, ``release_angle``, ``restitution``,
  ``t_impact``, ``contact``, ``contact_stiffness``; ``strike_point``: its distance from the last
  joint along the last link [m]; ``strike_form``: ``pulse`` or ``collision``), read by
  ``make_disturbance("impact")``;
* a field of the push (``tau_push`` [N·m] about the last joint, ``t_push``, ``t_release``;
  ``push_point``: where on the last link [m]), read by ``make_disturbance("push")``.

Every value is checked against the single joint's range of that name (``engine/specs.py``);
the first bad one raises a ``ParameterError`` naming it (``K.4`` on a 3-joint arm: the index).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fjmpc_lab.engine.arm import ArmParams, robot
from fjmpc_lab.engine.arm_reference import ArmReference, make_arm_reference
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.engine.specs import SPECS, check, check_number, parse_value
from fjmpc_lab.errors import ParameterError

DRIVE = ("K", "B", "tau_max", "d_theta")  #: per-joint values of ``ArmParams``
REFERENCE_PER_JOINT = ("amplitude", "offset")  #: per-joint values of the reference
REFERENCE_FIELDS = ("T", "t0", "f0", "f1", "frequency")  #: the reference's shared fields
GAINS = tuple(f.name for f in dataclasses.fields(Gains))  #: the controllers' gains
#: the pendulum strike's fields (``engine.arm_strike``): the single joint's pendulum and the point
STRIKE = (
    "m_p",
    "l_p",
    "release_angle",
    "restitution",
    "t_impact",
    "contact",
    "contact_stiffness",
    "strike_point",
    "strike_form",
)
PUSH = ("tau_push", "t_push", "t_release", "push_point")  #: the push's fields (``engine.arm_push``)
#: whose range a name takes
_SPEC_OF = {"offset": "amplitude", "T": "duration", "t0": "time", "strike_point": "l_p", "push_point": "l_p"}


@dataclass(frozen=True)
class ArmSetup:
    """A checked arm run: the arm, the controller and its gains, the reference and the duration."""

    robot: str
    params: ArmParams
    controller: str
    reference: str
    duration: float | None = None
    gains: dict[str, Any] = field(default_factory=dict)  # overrides of the controller's preset
    amplitude: tuple[float, ...] | None = None
    offset: tuple[float, ...] | None = None
    ref_fields: dict[str, Any] = field(default_factory=dict)
    strike: dict[str, Any] = field(default_factory=dict)  # the pendulum strike's fields
    push: dict[str, Any] = field(default_factory=dict)  # the push's fields

    @property
    def n(self) -> int:
        return len(self.params.K)

    def make_gains(self, controller: str | None = None) -> Gains | None:
        """The controller's Table I preset with this setup's gains (None: the preset as it is)."""
        if not self.gains:
            return None
        from fjmpc_lab.engine.controllers import PRESETS

        name = controller or self.controller
        return dataclasses.replace(PRESETS.get(name, Gains()), **self.gains)

    def make_disturbance(self, kind: str | None) -> Any:
        """The disturbance ``kind`` on the arm: None ("none"), the pendulum strike ("impact": an
        ``ArmStrike`` with this setup's fields) or the push ("push": an ``ArmPush``); the wall is
        refused (not on the arm yet), and so are the fields of a disturbance not asked for."""
        kind = kind or "none"
        if kind not in ("none", "impact", "push"):
            raise ParameterError("--disturbance", "none, impact or push on the arm (a wall: not on the arm yet)", kind)
        for given, wants in ((self.strike, "impact"), (self.push, "push")):
            if given and kind != wants:
                raise ParameterError("--disturbance", f"{wants} for the settings {', '.join(given)}", kind)
        if kind == "none":
            return None
        if kind == "push":
            from fjmpc_lab.engine.arm_push import ArmPush
            from fjmpc_lab.engine.arm_strike import on_last_link
            from fjmpc_lab.engine.environment import Push

            point = self.push.get("push_point")
            if point is not None:
                on_last_link(self.params.urdf, point, "push_point")
            return ArmPush(Push(**{k: v for k, v in self.push.items() if k != "push_point"}), point)
        from fjmpc_lab.engine.arm_strike import ArmStrike, on_last_link
        from fjmpc_lab.engine.disturbances import PendulumImpact

        fields = {k: v for k, v in self.strike.items() if not k.startswith("strike_")}
        form = self.strike.get("strike_form", "pulse")
        point = self.strike.get("strike_point")
        if point is not None:
            on_last_link(self.params.urdf, point, "strike_point")
        return ArmStrike(PendulumImpact(**fields), point, form)

    def make_reference(self, arm: Any) -> ArmReference:
        """The per-joint reference, its default amplitudes fitted to ``arm`` (``arm_reference``)."""
        return make_arm_reference(
            self.reference, self.n, amplitude=self.amplitude, offset=self.offset, arm=arm, **self.ref_fields
        )


def arm_setup(
    robot_name: str,
    controller: str,
    reference: str,
    *,
    duration: float | None = None,
    urdf: str | Path | None = None,
    settings: dict[str, Any] | None = None,
) -> ArmSetup:
    """The checked setup of ``robot_name`` (``arm.ROBOTS``) with ``settings`` (module docstring).

    Args:
        urdf: another URDF for the robot's links (its per-joint drive values stay); checked when the arm is built.
        settings: name → value; a value may be text (``"0.1,0.2"``, from a command line).
    """
    base = robot(robot_name)
    n = len(base.K)
    from fjmpc_lab.engine.arm_control.registry import ARM_CONTROLLERS
    from fjmpc_lab.engine.references import REFERENCES

    if controller not in ARM_CONTROLLERS:
        raise ParameterError("controller", "one of " + ", ".join(ARM_CONTROLLERS) + " (on the arm)", controller)
    if reference not in REFERENCES:
        raise ParameterError("reference", "one of " + ", ".join(REFERENCES), reference)
    if duration is not None:
        duration = check_number("duration", duration)
    per_joint: dict[str, list[float]] = {}
    gains: dict[str, Any] = {}
    ref_fields: dict[str, Any] = {}
    strike: dict[str, Any] = {}
    push: dict[str, Any] = {}
    for key, value in (settings or {}).items():
        name, dot, index = str(key).partition(".")
        if name in DRIVE or name in REFERENCE_PER_JOINT:
            current = per_joint.setdefault(name, _defaults(base, name, n, reference))
            if dot:
                i = _joint_index(key, index, n)
                current[i - 1] = _number(key, name, value)
            else:
                current[:] = _values(name, value, n)
        elif dot:
            raise ParameterError(key, f"NAME.i with NAME one of {', '.join(DRIVE + REFERENCE_PER_JOINT)}", key)
        elif name in REFERENCE_FIELDS:
            ref_fields[name] = _number(name, name, value)
        elif name == "strike_form":
            from fjmpc_lab.engine.arm_strike import FORMS

            if value not in FORMS:
                raise ParameterError("strike_form", " or ".join(FORMS), str(value)[:40])
            strike[name] = value
        elif name in STRIKE:
            strike[name] = _number(name, name, value)
        elif name in PUSH:
            push[name] = _number(name, name, value)
        elif name in GAINS:
            v = parse_value(name, value) if isinstance(value, str) else value
            gains[name] = v if SPECS[name].kind == "choice" else check(name, v)
        else:
            allowed = (
                ", ".join((*DRIVE, *REFERENCE_PER_JOINT, *REFERENCE_FIELDS, *STRIKE, *PUSH))
                + " or a gain ("
                + GAINS[0]
                + ", …)"
            )
            raise ParameterError("--set", f"NAME=VALUE with NAME one of {allowed} on the arm", key)
    drive = {k: tuple(per_joint.get(k, _defaults(base, k, n, reference))) for k in DRIVE}
    params = ArmParams(
        Path(urdf) if urdf is not None else base.urdf,
        drive["K"],
        drive["B"],
        drive["tau_max"],
        drive["d_theta"],
        base.Ts,
        base.substeps,
    )
    amp = tuple(per_joint["amplitude"]) if "amplitude" in per_joint else None
    off = tuple(per_joint["offset"]) if "offset" in per_joint else None
    setup = ArmSetup(robot_name, params, controller, reference, duration, gains, amp, off, ref_fields, strike, push)
    make_arm_reference(reference, n, amplitude=amp or 0.0, offset=off, **ref_fields)  # its fields checked now
    return setup


def _defaults(base: ArmParams, name: str, n: int, reference: str) -> list[float]:
    """Each joint's value before a ``NAME.i`` changes one: the robot's, the kind's amplitude, offset 0."""
    if name in DRIVE:
        return [float(v) for v in getattr(base, name)]
    if name == "amplitude":
        from fjmpc_lab.engine.references import make_reference

        return [float(getattr(make_reference(reference), "amplitude", 0.0))] * n
    return [0.0] * n


def _joint_index(key: str, text: str, n: int) -> int:
    try:
        i = int(text)
    except ValueError:
        i = 0
    if not 1 <= i <= n:
        raise ParameterError(key, f"a joint index in [1, {n}] (the arm has {n} joints)", text)
    return i


def _number(key: str, name: str, value: Any) -> float:
    spec = SPECS[_SPEC_OF.get(name, name)]
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ParameterError(key, "a number", value[:40]) from None
    return check_number(key, value, spec)


def _values(name: str, value: Any, n: int) -> list[float]:
    if isinstance(value, str):
        value = [v for v in value.split(",")] if "," in value else value
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != n:
            raise ParameterError(name, f"one value or {n}, one per joint", f"{len(value)} values")
        return [_number(f"{name}.{i + 1}", name, v) for i, v in enumerate(value)]
    return [_number(name, name, value)] * n


__all__ = ["DRIVE", "GAINS", "PUSH", "REFERENCE_FIELDS", "REFERENCE_PER_JOINT", "STRIKE", "ArmSetup", "arm_setup"]

"""One run's setup as one object: the model, the gains, the true plant, the reference, the rest.

A ``Scenario`` is what every entry point builds from flat registry names
(``fjmpc_lab.engine.specs``): ``fjmpc-lab run``'s ``--set``, a sweep's grid point, a
report's rerun command, the lab's sweep of its setup. ``Scenario.from_settings(flat)``
builds it (every value checked by its spec, an unknown name refused naming the nearest
known one) and ``settings()`` gives the flat dict back: ``from_settings(s.settings()) == s``.

The names, by group (``GROUPS``): ``controller``; the model ``JointParams`` fields (eqs.
1-2: the joint the controllers are built on); the ``Gains`` fields (Table I; unset ones
keep the controller's preset); ``reference``, ``amplitude`` (None: the reference's own)
and ``duration`` (None: the reference's own) [s]; the safety envelope (``safety``,
``stop``, ``dq_max``, ``deflection_max``, ``tau_stop``); ``disturbance`` ("none", "impact",
"push" or "wall") and the fields of that one (the others' are not read); the realism's
``plant.*``, ``sensor.*``, ``seed``, ``impact``, and as input only ``realism``, a preset
applied before those entries.

A new parameter of one of these classes is a registry entry and a field of its class:
the groups are read off the dataclasses, so every entry point takes it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.environment import Push, Wall
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.realism import NAMES as REALISM_NAMES
from fjmpc_lab.engine.realism import Realism, make_realism
from fjmpc_lab.engine.references import Reference, make_reference
from fjmpc_lab.engine.safety import SafetyEnvelope
from fjmpc_lab.engine.specs import SPECS, check, check_number, nearest
from fjmpc_lab.errors import ParameterError

if TYPE_CHECKING:
    from fjmpc_lab.engine.controllers import Controller


def _fields(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


MODEL_NAMES = _fields(JointParams)  #: the model's parameters (eqs. 1-2)
GAIN_NAMES = _fields(Gains)  #: the controller's settings (Table I)
#: the envelope's fields by their registry names ("safety": ``enabled``)
SAFETY_NAMES = (*(n for n in _fields(SafetyEnvelope) if n != "enabled"), "safety")
PENDULUM_NAMES = _fields(PendulumImpact)  #: read only with ``disturbance = "impact"``
#: what a scenario may have act on the link
ScenarioDisturbance = PendulumImpact | Push | Wall
#: each disturbance's class by its ``disturbance`` name; its fields are read only with that name
DISTURBANCES: dict[str, type[ScenarioDisturbance]] = {"impact": PendulumImpact, "push": Push, "wall": Wall}
DISTURBANCE_NAMES = tuple(n for cls in DISTURBANCES.values() for n in _fields(cls))
#: every name ``from_settings`` takes, by group, in the order ``settings()`` gives them
GROUPS: dict[str, tuple[str, ...]] = {
    "controller": ("controller",),
    "model": MODEL_NAMES,
    "gains": GAIN_NAMES,
    "reference": ("reference", "amplitude", "duration"),
    "safety": SAFETY_NAMES,
    "disturbance": ("disturbance", *DISTURBANCE_NAMES),
    "realism": ("realism", *REALISM_NAMES),
}
NAMES: tuple[str, ...] = tuple(n for names in GROUPS.values() for n in names)


def check_names(
    names: Mapping[str, Any] | tuple[str, ...], allowed: tuple[str, ...] = NAMES, what: str = "a scenario setting"
) -> None:
    """Refuse the first name not in ``allowed``, in one line naming it and the nearest allowed one."""
    for name in names:
        if name not in allowed:
            near = nearest(str(name), allowed)
            hint = f" (did you mean {near}?)" if near else ""
            raise ParameterError(str(name)[:40], f"{what}{hint}, one of " + ", ".join(allowed))


@dataclass(frozen=True)
class Scenario:
    """One run's setup (defaults: MPC-fast on the septic, the paper's joint, the ideal twin).

    Attributes:
        controller: a registered controller's name.
        model: the joint the controllers are built on (``JointParams``, SI units).
        gains: the controller's settings (its Table I preset if None).
        realism: the true plant (``plant``), the sensors, the seed and the impact model.
        reference: the reference's name; amplitude: its amplitude [rad] (None: its own).
        duration: simulated time [s] (None: the reference's own).
        safety: the safety envelope.
        disturbance: the pendulum impact, a push or a wall (``fjmpc_lab.engine.environment``), or None.
    """

    controller: str = SPECS["controller"].default
    model: JointParams = field(default_factory=JointParams)
    gains: Gains = None  # type: ignore[assignment]  # None: the controller's preset (set below)
    realism: Realism = field(default_factory=Realism)
    reference: str = SPECS["reference"].default
    amplitude: float | None = None
    duration: float | None = None
    safety: SafetyEnvelope = field(default_factory=SafetyEnvelope)
    disturbance: ScenarioDisturbance | None = None

    def __post_init__(self) -> None:
        from fjmpc_lab.engine.controllers import PRESETS
        from fjmpc_lab.engine.controllers.registry import controller_class

        controller_class(self.controller)  # refuses an unknown name, listing the registered ones
        if self.gains is None:
            object.__setattr__(self, "gains", PRESETS[self.controller])
        if self.amplitude is not None:
            object.__setattr__(self, "amplitude", check_number("amplitude", self.amplitude))
        self.make_reference()  # the name, and the amplitude against this reference's fields
        if self.duration is not None:
            object.__setattr__(self, "duration", check_number("duration", self.duration))

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any]) -> Scenario:
        """The scenario of values by registry name (``{"controller": "sp", "K": 1000.0, "plant.K": 900.0}``).

        Unset names keep their defaults (a gain: the controller's preset); ``realism`` is a
        preset applied before the ``plant.*``/``sensor.*`` entries; the pendulum's fields are
        read only with ``disturbance = "impact"``.

        Raises:
            ParameterError: an unknown name (naming the nearest known one) or a bad value.
        """
        from fjmpc_lab.engine.controllers import PRESETS
        from fjmpc_lab.engine.controllers.registry import controller_class

        check_names(settings)
        s = dict(settings)
        controller = s.get("controller", SPECS["controller"].default)
        controller_class(controller)  # the name checked before its preset is read
        model = JointParams(**{n: s[n] for n in MODEL_NAMES if n in s})
        gains = dataclasses.replace(PRESETS[controller], **{n: s[n] for n in GAIN_NAMES if n in s})
        realism = make_realism(s.get("realism", "ideal"), {n: s[n] for n in REALISM_NAMES if n in s})
        safety = SafetyEnvelope(
            enabled=check("safety", s.get("safety", True)), **{n: s[n] for n in SAFETY_NAMES[:-1] if n in s}
        )
        kind = check("disturbance", s.get("disturbance", "none"))
        disturbance = None
        if kind != "none":
            cls_d = DISTURBANCES[kind]
            disturbance = cls_d(**{n: s[n] for n in _fields(cls_d) if n in s})
        return cls(
            controller,
            model,
            gains,
            realism,
            s.get("reference", SPECS["reference"].default),
            s.get("amplitude"),
            s.get("duration"),
            safety,
            disturbance,
        )

    def settings(self) -> dict[str, Any]:
        """Every value by registry name, in ``GROUPS`` order (no ``realism`` preset: its entries)."""
        out: dict[str, Any] = {"controller": self.controller}
        out |= {n: getattr(self.model, n) for n in MODEL_NAMES}
        out |= {n: getattr(self.gains, n) for n in GAIN_NAMES}
        out |= {"reference": self.reference, "amplitude": self.amplitude, "duration": self.duration}
        out |= {n: getattr(self.safety, n) for n in SAFETY_NAMES[:-1]} | {"safety": self.safety.enabled}
        d = self.disturbance
        out["disturbance"] = "none" if d is None else next(k for k, c in DISTURBANCES.items() if isinstance(d, c))
        if d is not None:
            out |= {n: getattr(d, n) for n in _fields(type(d))}
        return out | self.realism.settings()

    def changed(self, base: Scenario | None = None) -> dict[str, Any]:
        """The settings that differ from ``base``'s (default: ``Scenario`` of this controller)."""
        base = base or Scenario(self.controller)
        ours, theirs = self.settings(), base.settings()
        return {n: v for n, v in ours.items() if n not in theirs or theirs[n] != v}

    def replace(self, settings: Mapping[str, Any]) -> Scenario:
        """A copy with the values of ``settings`` (registry names) changed."""
        return Scenario.from_settings({**self.settings(), **settings})

    @property
    def plant(self) -> JointParams:
        """The true plant's parameters: the model's, with each set ``plant.*`` replacing its own."""
        return self.realism.true_joint(self.model)

    def make_reference(self) -> Reference:
        """The reference object (``amplitude`` None: its own)."""
        return make_reference(self.reference, **({} if self.amplitude is None else {"amplitude": self.amplitude}))

    def make_controller(self) -> Controller:
        """The controller built on the model with these gains (``fjmpc_lab.engine.controllers``)."""
        from fjmpc_lab.engine.controllers import make_controller

        return make_controller(self.controller, self.model, self.gains)

    @property
    def seconds(self) -> float:
        """Simulated time [s]: ``duration``, else the reference's own."""
        return self.make_reference().duration if self.duration is None else self.duration


__all__ = [
    "DISTURBANCES",
    "GAIN_NAMES",
    "GROUPS",
    "MODEL_NAMES",
    "NAMES",
    "PENDULUM_NAMES",
    "SAFETY_NAMES",
    "Scenario",
    "check_names",
]

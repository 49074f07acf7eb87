"""What the lab lets a student change: one ``Control`` per quantity, read from the registry.

Every control is a parameter of ``fjmpc_lab.engine.specs.SPECS``: its label, unit, hint and the
slider's range and step come from there (the slider range lies inside the engine's valid
range; a test checks it). A value from a client outside its slider's range is refused
(``check_value``). The controllers offered and the gains each reads come from the
controller registry at the time they are asked for, so a registered controller appears.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from fjmpc_lab.engine.controllers import controller_names
from fjmpc_lab.engine.controllers.registry import USES
from fjmpc_lab.engine.references import REFERENCES
from fjmpc_lab.engine.specs import SPECS, check
from fjmpc_lab.errors import ParameterError


class Control(NamedTuple):
    """One adjustable quantity: name, kind, slider range [lo, hi] and step, label, hint."""

    name: str
    kind: str  # float, int, weights, choice, bool
    lo: float = 0.0
    hi: float = 0.0
    step: float = 0.0
    label: str = ""
    hint: str = ""
    choices: tuple[str, ...] = ()


#: the lab's controls, in the order of its folders
LAB_PARAMETERS = (
    "controller",
    "reference",
    "amplitude",
    "K",
    "B",
    "M",
    "tau_max",
    "gamma_rf",
    "zeta_f",
    "omega_n",
    "zeta",
    "N_P",
    "N_C",
    "Q_y",
    "Q_u",
    "solver",
    "terminal_cost",
    "slow_inertia",
    "speed",
    "max_speed",
    "paused",
    "safety",
    "stop",
    "tau_stop",
    "exaggeration",
    "torque_view",
    "plot_window",
    "plot_back",
    "m_p",
    "release_angle",
    "K_O",
    "tau_push",
    "push",
    "wall",
    "q_wall",
    "k_wall",
    *(
        HARDWARE_PARAMETERS := (
            "realism",
            "error.K",
            "error.B",
            "error.M",
            "plant.d_theta",
            "plant.coulomb",
            "plant.stiction",
            "plant.mu_load",
            "plant.link_mode",
            "sensor.tau_noise",
            "sensor.tau_offset",
            "sensor.dtau",
            "sensor.dtau_cutoff",
            "sensor.tau_cutoff",
            "sensor.q_from",
            "sensor.encoder_bits",
            "sensor.delay",
            "seed",
            "impact",
            "preview",
            "fast_rate",
            "full_outputs",
            "full_ref",
        )
    ),
)


def options(name: str) -> tuple[str, ...]:
    """The options of a choice control now (controllers and references from their registries)."""
    if name == "controller":
        return controller_names()
    if name == "reference":
        return tuple(REFERENCES)
    return SPECS[name].choices


def _control(name: str) -> Control:
    s = SPECS[name]
    unit = f" [{s.unit}]" if s.unit and s.unit != "steps" else (" [steps]" if s.unit == "steps" else "")
    lo, hi, step = s.slider or (s.lo, s.hi, 0.0)
    return Control(name, s.kind, lo, hi, step, s.label + unit, s.hint, options(name))


CONTROLS: dict[str, Control] = {name: _control(name) for name in LAB_PARAMETERS}

__all__ = [
    "CONTROLS",
    "HARDWARE_PARAMETERS",
    "USES",
    "Control",
    "check_click",
    "check_value",
    "format_weights",
    "one_of",
    "options",
]


def check_value(name: str, value: Any, choices: tuple[str, ...] | None = None) -> Any:
    """``value`` checked against the lab's control ``name`` (its slider range), else ParameterError.

    Args:
        name: a key of ``CONTROLS``.
        value: what a client sent: any type, any size, NaN.
        choices: the options of a choice known only at run time (the installed solvers);
            by default ``options(name)``.
    """
    if name not in CONTROLS:
        return check(str(name)[:40], value)  # refuses it, naming the known parameters
    if SPECS[name].kind == "choice" and choices is None:
        choices = options(name)
    return check(name, value, lab=True, choices=choices)


def check_click(raw: Any) -> bool:
    """A button's raw value from a client: a click is ``true`` and nothing else."""
    if raw is not True:
        raise ParameterError("button", "a click (true)", str(raw)[:40])
    return True


def one_of(name: str, options: tuple[str, ...] | Callable[[], tuple[str, ...]]) -> Callable[[Any], str]:
    """The raw check of a dropdown ``name``: one of ``options`` (or of what the callable offers now)."""

    def check(raw: Any) -> str:
        now = options() if callable(options) else options
        if not isinstance(raw, str) or raw not in now:
            raise ParameterError(name, "one of " + ", ".join(now)[:200], str(raw)[:40])
        return raw

    return check


def format_weights(w: tuple[float, ...]) -> str:
    """Weights as the text a student types: ``1, 0.005``."""
    return ", ".join(f"{x:g}" for x in w)

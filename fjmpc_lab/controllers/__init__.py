"""The five controllers of the paper, by name: ``make_controller("mpc-fast", joint, gains)``."""

from __future__ import annotations

from fjmpc_lab.controllers.base import STATUS_FALLBACK, STATUS_OK, Controller, ControlOutput
from fjmpc_lab.controllers.motor_pd import MotorPD
from fjmpc_lab.controllers.mpc_fast import MPCFast
from fjmpc_lab.controllers.mpc_full import MPCFull
from fjmpc_lab.controllers.mpc_slow import MPCSlow
from fjmpc_lab.controllers.singular_perturbation import SingularPerturbation, SPLaw
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.params import PRESETS, Gains, JointParams

CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c for c in (MotorPD, SingularPerturbation, MPCFull, MPCSlow, MPCFast)
}


def make_controller(name: str, joint: JointParams | None = None, gains: Gains | None = None) -> Controller:
    """Controller ``name`` for ``joint`` with ``gains`` (default: its Table I preset)."""
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise ParameterError("controller", "one of " + ", ".join(CONTROLLERS), name)
    return cls(joint or JointParams(), gains or PRESETS[name])


__all__ = [
    "CONTROLLERS",
    "STATUS_FALLBACK",
    "STATUS_OK",
    "ControlOutput",
    "Controller",
    "MPCFast",
    "MPCFull",
    "MPCSlow",
    "MotorPD",
    "SPLaw",
    "SingularPerturbation",
    "make_controller",
]

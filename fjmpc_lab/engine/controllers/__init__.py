"""The controllers of the paper, by name: ``make_controller("mpc-fast", joint, gains)``.

Each is registered here, in the order every list shows them; a new controller is one
module with its ``Controller`` subclass (its ``compute`` and, beside it, its ``array_law``
for batches: ``arrays.ArrayLaw``) and one ``register(...)`` line below.
"""

from __future__ import annotations

from fjmpc_lab.engine.controllers.arrays import ArrayLaw
from fjmpc_lab.engine.controllers.base import STATUS_FALLBACK, STATUS_OK, Controller, ControlOutput, MPCStructure
from fjmpc_lab.engine.controllers.motor_pd import MotorPD
from fjmpc_lab.engine.controllers.mpc import MPCController
from fjmpc_lab.engine.controllers.mpc_fast import MPCFast
from fjmpc_lab.engine.controllers.mpc_full import MPCFull
from fjmpc_lab.engine.controllers.mpc_slow import MPCSlow
from fjmpc_lab.engine.controllers.registry import (
    CONTROLLERS,
    PRESETS,
    controller_names,
    make_controller,
    register,
    unregister,
)
from fjmpc_lab.engine.controllers.singular_perturbation import SingularPerturbation, SPLaw

register(MotorPD)
register(SingularPerturbation)
register(MPCFull)
register(MPCSlow)
register(MPCFast)

__all__ = [
    "CONTROLLERS",
    "PRESETS",
    "STATUS_FALLBACK",
    "STATUS_OK",
    "ArrayLaw",
    "ControlOutput",
    "Controller",
    "MPCFast",
    "MPCController",
    "MPCFull",
    "MPCSlow",
    "MPCStructure",
    "MotorPD",
    "SPLaw",
    "SingularPerturbation",
    "controller_names",
    "make_controller",
    "register",
    "unregister",
]

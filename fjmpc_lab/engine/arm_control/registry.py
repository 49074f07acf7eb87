"""The arm's controllers by name: the single joint's five names, each for n joints.

``ARM_CONTROLLERS`` maps a name to its ``ArmController`` class (filled as the modules land);
``arm_controller(name, arm, gains)`` builds one, ``gains`` defaulting to the single joint's
Table I preset of that name (``fjmpc_lab.engine.controllers.PRESETS``).
"""

from __future__ import annotations

from typing import Any

from fjmpc_lab.engine.arm_control.base import ArmController
from fjmpc_lab.engine.arm_control.motor_pd import ArmMotorPD
from fjmpc_lab.engine.arm_control.mpc_fast import ArmMPCFast
from fjmpc_lab.engine.arm_control.mpc_full import ArmMPCFull
from fjmpc_lab.engine.arm_control.mpc_slow import ArmMPCSlow
from fjmpc_lab.engine.arm_control.sp import ArmSP
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.errors import ParameterError

#: the arm's controllers, in the joint's order
ARM_CONTROLLERS: dict[str, type[ArmController]] = {
    c.name: c for c in (ArmMotorPD, ArmSP, ArmMPCFast, ArmMPCSlow, ArmMPCFull)
}


def arm_controller(name: str, arm: Any, gains: Gains | None = None) -> ArmController:
    """Controller ``name`` for ``arm`` with ``gains`` (the joint's Table I preset if None).

    Raises:
        ParameterError: ``name`` is not one of ``ARM_CONTROLLERS``, ``gains`` is not a ``Gains``,
            or its values do not fit the arm (e.g. Q_y's length), in one line naming it.
    """
    cls = ARM_CONTROLLERS.get(name) if isinstance(name, str) else None
    if cls is None:
        raise ParameterError("controller", "one of " + ", ".join(ARM_CONTROLLERS), name)
    if gains is None:
        from fjmpc_lab.engine.controllers import PRESETS

        gains = PRESETS[name]
    elif not isinstance(gains, Gains):
        raise ParameterError("gains", "a Gains (fjmpc_lab.engine.params)", type(gains).__name__)
    variant = getattr(cls, "variant", None)  # (MPC-fast with its τ_ext observer when K_O > 0)
    return (variant(gains) if variant is not None else cls)(arm, gains)

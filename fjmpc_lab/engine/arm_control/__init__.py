"""The five controllers on the n-joint arm (``fjmpc_lab.engine.arm``), by name.

``arm_controller(name, arm, gains)`` builds one; ``ARM_CONTROLLERS`` lists the classes. Each
takes the measurement y (6, n) and the reference window r (preview + 1, 4, n) and returns an
``ArmOutput``; the single joint's controllers (``fjmpc_lab.engine.controllers``) are reused,
not rewritten, wherever the arm's law is the joint's one joint at a time.
"""

from fjmpc_lab.engine.arm_control.base import ArmController, ArmOutput
from fjmpc_lab.engine.arm_control.registry import ARM_CONTROLLERS, arm_controller

__all__ = ["ARM_CONTROLLERS", "ArmController", "ArmOutput", "arm_controller"]

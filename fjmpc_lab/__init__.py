"""fjmpc_lab: MPC at the two time scales of a flexible joint (Iskandar et al., RA-L 2022).

Headless use::

    from fjmpc_lab import simulate
    tr = simulate("mpc-fast", "chirp")
    print(tr.metrics["pos_rmse"])

    # the same on a hardware-like joint: the plant apart from the model, real sensors
    from fjmpc_lab import make_realism
    tr = simulate("mpc-fast", "chirp", realism=make_realism("hardware", {"plant.K": 300.0}))
    print(tr.metrics["pos_rmse"], tr.tau_meas[:5])

    # a whole setup from the registry's flat names (those of ``fjmpc-lab run --set``), and back
    from fjmpc_lab import Scenario
    sc = Scenario.from_settings({"controller": "sp", "K": 1000.0, "realism": "hardware"})
    tr = simulate(sc.make_controller(), sc.make_reference(), safety=sc.safety, realism=sc.realism)
    assert Scenario.from_settings(sc.settings()) == sc
"""

from fjmpc_lab.engine.controllers import CONTROLLERS, PRESETS, make_controller
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.realism import REALISM, Realism, make_realism
from fjmpc_lab.engine.references import REFERENCES, make_reference
from fjmpc_lab.engine.safety import SafetyEnvelope
from fjmpc_lab.engine.scenario import Scenario
from fjmpc_lab.errors import FjmpcLabError, ParameterError, SolverError
from fjmpc_lab.runs.simulate import Runner, simulate
from fjmpc_lab.runs.trajectory import Trajectory
from fjmpc_lab.version import __version__ as __version__

__all__ = [
    "CONTROLLERS",
    "PRESETS",
    "REALISM",
    "REFERENCES",
    "FjmpcLabError",
    "Gains",
    "JointParams",
    "ParameterError",
    "PendulumImpact",
    "Realism",
    "Runner",
    "SafetyEnvelope",
    "Scenario",
    "SolverError",
    "Trajectory",
    "make_controller",
    "make_realism",
    "make_reference",
    "simulate",
]

"""The coarse analysis maps the lab shows: their grids, their cache keys and their computation.

The lab's Analysis tab shows the SP validity map (Fig. 5) for the session's outer-loop
settings and the real-time feasibility map (Fig. 4). Both are computed here on coarse
grids (~0.3 s for validity, a few seconds for feasibility), in a worker process owned by
the lab server (``fjmpc_lab.app.infra.maps``), which also renders and caches them. Nothing here
keeps state or imports the UI.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from fjmpc_lab.analysis.feasibility import FeasibilityMap, feasibility_map
from fjmpc_lab.analysis.validity import ValidityMap, validity_map
from fjmpc_lab.engine.params import Gains, JointParams

LIVE_K = np.geomspace(30.0, 1e4, 24)  #: coarse stiffness axis [N·m/rad]
LIVE_GAMMA = np.linspace(1.0, 10.0, 24)  #: coarse shaping axis
LIVE_N_P = (10, 20, 50, 100, 200, 400)  #: coarse prediction horizons [steps]
LIVE_N_C = (1, 2, 5, 10, 20, 50, 100, 200)  #: coarse control horizons [steps]


def validity_key(joint: JointParams, gains: Gains) -> tuple:
    """What the coarse validity map depends on (not K, γ_rf: they are its axes)."""
    return (
        "validity",
        joint.M,
        joint.B,
        joint.tau_max,
        joint.Ts,
        joint.d_q,
        joint.d_theta,
        gains.omega_n,
        gains.zeta,
        gains.zeta_f,
    )


def feasibility_key(joint: JointParams, gains: Gains) -> tuple:
    """What the coarse feasibility map depends on: the solver and the period."""
    return ("feasibility", gains.solver, joint.Ts)


def compute_data(key: tuple, joint: JointParams, gains: Gains) -> ValidityMap | FeasibilityMap:
    """The coarse map behind ``key`` (runs in a worker process)."""
    j = replace(joint, mgl=0.0)  # the batch map needs the linear joint (gravity ignored)
    if key[0] == "validity":
        return validity_map(LIVE_K, LIVE_GAMMA, (gains.omega_n,), joint=j, zeta=gains.zeta, zeta_f=gains.zeta_f)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return feasibility_map(
            None, LIVE_N_P, LIVE_N_C, (gains.solver,), joint=j, record_steps=60, budget_s=0.01, min_samples=10
        )


__all__ = ["LIVE_GAMMA", "LIVE_K", "LIVE_N_C", "LIVE_N_P", "compute_data", "feasibility_key", "validity_key"]

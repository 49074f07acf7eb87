"""Parameters of the joint and of the controllers as frozen dataclasses.

Their fields are validated against the parameter registry (``fjmpc_lab.engine.specs``), which
also serves ``--set NAME=VALUE``, JSON files and the lab. Values are SI throughout.
The defaults are the paper's joint (Sec. IV) and ``PRESETS`` its Table I.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from fjmpc_lab.engine.specs import SPECS, Spec, check, check_number, parse_value
from fjmpc_lab.errors import ParameterError


@dataclass(frozen=True)
class JointParams:
    """One flexible joint, eqs. (1)-(2): link M q̈ = τ − g(q) + τ_ext, motor B θ̈ = τ_m − τ.

    Attributes:
        M: link inertia [kg·m²].
        B: motor inertia (reflected through the gear) [kg·m²].
        K: joint stiffness; elastic torque τ = K(θ − q) [N·m/rad].
        tau_max: drive torque limit, commands are clipped to ±tau_max [N·m].
        Ts: control period, input held over it (zero-order hold) [s].
        d_q: link-side viscous friction [N·m·s/rad]; off by default.
        d_theta: motor-side viscous friction [N·m·s/rad]; off by default.
        mgl: gravity g(q) = mgl·sin(q) on the link [N·m]; off by default.
    """

    M: float = 1.0
    B: float = 0.598
    K: float = 362.0
    tau_max: float = 100.0
    Ts: float = 1e-3
    d_q: float = 0.0
    d_theta: float = 0.0
    mgl: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check(f.name, getattr(self, f.name)))

    @property
    def omega_fast(self) -> float:
        """Natural frequency of the free joint's vibration, √(K(1/M + 1/B)) [rad/s]."""
        return math.sqrt(self.K * (1.0 / self.M + 1.0 / self.B))

    def gravity(self, q: float) -> float:
        """Gravity torque g(q) on the link [N·m]."""
        return self.mgl * math.sin(q) if self.mgl else 0.0


@dataclass(frozen=True)
class Gains:
    """Controller settings (paper Table I); each controller reads the fields it uses.

    Attributes:
        omega_n: outer-loop natural frequency [rad/s]; K_q = (M + B_d)·ω_n².
        zeta: outer-loop damping ratio; D_q = 2ζω_n(M + B_d).
        gamma_rf: shaping ratio B·B_d⁻¹ of the apparent motor inertia; K_T = γ_rf − 1.
        zeta_f: damping ratio of the SP torque loop, sets ε·K_S.
        N_P: prediction horizon [steps of Ts].
        N_C: control horizon [steps]; the input is held after N_C.
        Q_y: output weights, one per output of the MPC's model.
        Q_u: input weight (one value, the same at every step of N_C).
        solver: QP backend name (see ``fjmpc_lab.engine.solvers``).
        terminal_cost: add the discrete-Riccati cost on the last predicted state.
        slow_inertia: MPC-slow's reading of the cascade: "natural" (the MPC commands τ_m,slow,
            model inertia M + B as in (20)) or "shaped" (it commands τ_d of (3), model M + B_d).
        preview: MPC-slow and MPC-full see the reference rows over the horizon (True) or the
            current row held over it (False).
        fast_rate: MPC-fast's τ̇_fast: "corrected" (τ̇ − τ̇_slow) or "literal" (τ̇, eq. (16) as printed).
        full_outputs: MPC-full's third output: "tau" (y = [q, q̇, τ]) or "dtheta" (y = [q, q̇, θ̇]).
        full_ref: MPC-full's reference state: "consistent" (the joint's inverse dynamics along
            q_d: θ_ref = q_d + (M q̈_d + g)/K, θ̇_ref its derivative) or "quasistatic" (the
            form before: θ̇_ref = q̇_d, no gravity).
        K_O: MPC-fast's external-torque observer gain [1/s]: 0 is eq. (14) as printed, with
            τ_ext left out of the quasi-steady torque; > 0 estimates τ_ext by the link's
            momentum, so that the link-side law (10) is the stiffness the link shows.
    """

    omega_n: float = 15.0
    zeta: float = 1.0
    gamma_rf: float = 1.0
    zeta_f: float = 1.0
    N_P: int = 50
    N_C: int = 5
    Q_y: tuple[float, ...] = (1.0, 5e-3)
    Q_u: tuple[float, ...] = (1.3,)
    solver: str = "daqp"
    terminal_cost: bool = True
    slow_inertia: str = "natural"
    preview: bool = True
    fast_rate: str = "corrected"
    full_outputs: str = "tau"
    full_ref: str = "consistent"
    K_O: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name != "solver":  # its name's form below; what is installed where it is built
                object.__setattr__(self, f.name, check(f.name, getattr(self, f.name)))
        if self.N_C > self.N_P:
            raise ParameterError("N_C", f"an integer in [1, N_P={self.N_P}]", self.N_C)
        from fjmpc_lab.engine.solvers import check_solver_name  # the form only: make_backend checks what is installed

        check_solver_name(self.solver)

    @property
    def K_T(self) -> float:
        """Torque-loop gain of eq. (3), K_T = γ_rf − 1."""
        return self.gamma_rf - 1.0


#: Paper Table I, one ``Gains`` per controller (N_P = 50, N_C = 5 for every MPC). Each
#: controller class declares its own (``preset``); the registry builds this dict, the
#: same object as ``fjmpc_lab.engine.controllers.PRESETS``, read here on first use.
PRESETS: dict[str, Gains]


def __getattr__(name: str) -> Any:
    if name == "PRESETS":  # late: the registry imports this module
        from fjmpc_lab.engine.controllers import PRESETS

        return PRESETS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


JOINT_FIELDS = frozenset(f.name for f in dataclasses.fields(JointParams))
GAIN_FIELDS = frozenset(f.name for f in dataclasses.fields(Gains))


def apply_overrides(joint: JointParams, gains: Gains, overrides: dict[str, Any]) -> tuple[JointParams, Gains]:
    """Return copies of ``joint`` and ``gains`` with ``overrides`` applied and validated."""
    unknown = set(overrides) - JOINT_FIELDS - GAIN_FIELDS
    if unknown:
        raise ParameterError(sorted(unknown)[0], "one of " + ", ".join(SPECS))
    j = {k: v for k, v in overrides.items() if k in JOINT_FIELDS}
    g = {k: v for k, v in overrides.items() if k in GAIN_FIELDS}
    return dataclasses.replace(joint, **j), dataclasses.replace(gains, **g)


def as_dict(obj: JointParams | Gains) -> dict[str, Any]:
    """Plain dict of a parameter object (tuples as lists), for JSON."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(obj).items()}


__all__ = [
    "GAIN_FIELDS",
    "JOINT_FIELDS",
    "PRESETS",
    "SPECS",
    "Gains",
    "JointParams",
    "Spec",
    "apply_overrides",
    "as_dict",
    "check_number",
    "field",
    "parse_value",
]

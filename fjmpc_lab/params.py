"""Parameters of the joint and of the controllers, with their valid ranges.

Every parameter has one `Spec` here: its kind, range, unit and label. The same table
validates Python calls, ``--set NAME=VALUE`` on the command line and values sent by a
browser, and gives the lab its slider ranges. Values are SI throughout.

The defaults are the paper's joint (Sec. IV) and ``PRESETS`` its Table I.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

from fjmpc_lab.errors import ParameterError

Kind = Literal["float", "int", "weights", "choice", "bool"]


class Spec(NamedTuple):
    """Kind, closed range [lo, hi] (lo excluded if ``lo_open``), unit and label of one parameter."""

    kind: Kind
    lo: float = 0.0
    hi: float = 0.0
    unit: str = ""
    label: str = ""
    lo_open: bool = False
    choices: tuple[str, ...] = ()


SPECS: dict[str, Spec] = {
    # joint (eqs. 1-2)
    "M": Spec("float", 0.0, 1e3, "kg·m²", "Link inertia M", lo_open=True),
    "B": Spec("float", 0.0, 1e3, "kg·m²", "Motor inertia B", lo_open=True),
    "K": Spec("float", 0.0, 1e6, "N·m/rad", "Joint stiffness K", lo_open=True),
    "tau_max": Spec("float", 0.0, 1e4, "N·m", "Torque limit τ_max", lo_open=True),
    "Ts": Spec("float", 1e-5, 0.1, "s", "Control period Ts"),
    "d_q": Spec("float", 0.0, 1e3, "N·m·s/rad", "Link viscous friction d_q"),
    "d_theta": Spec("float", 0.0, 1e3, "N·m·s/rad", "Motor viscous friction d_θ"),
    "mgl": Spec("float", 0.0, 1e4, "N·m", "Link gravity torque m·g·l"),
    # controllers (Table I)
    "omega_n": Spec("float", 0.0, 1e3, "rad/s", "Outer-loop frequency ω_n", lo_open=True),
    "zeta": Spec("float", 0.0, 10.0, "", "Outer-loop damping ζ", lo_open=True),
    "gamma_rf": Spec("float", 0.1, 100.0, "", "Inertia shaping γ_rf = B·B_d⁻¹"),
    "zeta_f": Spec("float", 0.0, 10.0, "", "Torque-loop damping ζ_f"),
    "N_P": Spec("int", 1, 500, "steps", "Prediction horizon N_P"),
    "N_C": Spec("int", 1, 500, "steps", "Control horizon N_C"),
    "Q_y": Spec("weights", 0.0, 1e12, "", "Output weights Q_y"),
    "Q_u": Spec("weights", 1e-12, 1e12, "", "Input weight Q_u"),
    "solver": Spec("choice", label="QP solver"),
    "terminal_cost": Spec("bool", label="Riccati terminal cost"),
    "slow_inertia": Spec("choice", label="MPC-slow model inertia", choices=("natural", "shaped")),
}


def _describe(name: str, spec: Spec) -> str:
    if spec.kind == "bool":
        return "true or false"
    if spec.kind == "choice":
        return "one of " + ", ".join(spec.choices)
    left = "(" if spec.lo_open else "["
    unit = f" {spec.unit}" if spec.unit and spec.unit != "steps" else ""
    what = {"int": "an integer in ", "float": "a number in ", "weights": "a list of numbers, each in "}
    return f"{what[spec.kind]}{left}{spec.lo:g}, {spec.hi:g}]{unit}"


def check_number(name: str, value: Any, spec: Spec | None = None) -> float:
    """Return ``value`` as a float in the range of ``SPECS[name]``, else raise ParameterError."""
    spec = spec or SPECS[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, _describe(name, spec), value)
    v = float(value)
    too_low = v <= spec.lo if spec.lo_open else v < spec.lo
    if not math.isfinite(v) or too_low or v > spec.hi:
        raise ParameterError(name, _describe(name, spec), value)
    if spec.kind == "int" and v != int(v):
        raise ParameterError(name, _describe(name, spec), value)
    return v


def _check_weights(name: str, value: Any) -> tuple[float, ...]:
    spec = SPECS[name]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = (value,)
    if not isinstance(value, (tuple, list)) or not 1 <= len(value) <= 8:
        raise ParameterError(name, _describe(name, spec) + " (1 to 8 entries)", value)
    return tuple(check_number(name, w, spec) for w in value)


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
            object.__setattr__(self, f.name, check_number(f.name, getattr(self, f.name)))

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
        solver: QP backend name (see ``fjmpc_lab.solvers``).
        terminal_cost: add the discrete-Riccati cost on the last predicted state.
        slow_inertia: MPC-slow's reading of the cascade: "natural" (the MPC commands τ_m,slow,
            model inertia M + B as in (20)) or "shaped" (it commands τ_d of (3), model M + B_d).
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

    def __post_init__(self) -> None:
        for name in ("omega_n", "zeta", "gamma_rf", "zeta_f"):
            object.__setattr__(self, name, check_number(name, getattr(self, name)))
        for name in ("N_P", "N_C"):
            object.__setattr__(self, name, int(check_number(name, getattr(self, name))))
        if self.N_C > self.N_P:
            raise ParameterError("N_C", f"an integer in [1, N_P={self.N_P}]", self.N_C)
        object.__setattr__(self, "Q_y", _check_weights("Q_y", self.Q_y))
        object.__setattr__(self, "Q_u", _check_weights("Q_u", self.Q_u))
        if not isinstance(self.terminal_cost, bool):
            raise ParameterError("terminal_cost", "true or false", self.terminal_cost)
        if self.slow_inertia not in SPECS["slow_inertia"].choices:
            raise ParameterError("slow_inertia", _describe("slow_inertia", SPECS["slow_inertia"]), self.slow_inertia)
        from fjmpc_lab.solvers import check_solver_name  # the form only: make_backend checks what is installed

        check_solver_name(self.solver)

    @property
    def K_T(self) -> float:
        """Torque-loop gain of eq. (3), K_T = γ_rf − 1."""
        return self.gamma_rf - 1.0


#: Paper Table I, one ``Gains`` per controller (N_P = 50, N_C = 5 for every MPC). Each
#: controller class declares its own (``preset``); the registry builds this dict, the
#: same object as ``fjmpc_lab.controllers.PRESETS``, read here on first use.
PRESETS: dict[str, Gains]


def __getattr__(name: str) -> Any:
    if name == "PRESETS":  # late: the registry imports this module
        from fjmpc_lab.controllers import PRESETS

        return PRESETS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def parse_value(name: str, text: str) -> Any:
    """Turn the text of ``--set NAME=TEXT`` into a value of that parameter's kind."""
    spec = SPECS.get(name)
    if spec is None:
        raise ParameterError("--set", "NAME=VALUE with NAME one of " + ", ".join(SPECS), name)
    text = text.strip()
    if spec.kind == "bool":
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ParameterError(name, "true or false", text)
    if spec.kind == "choice":
        return text
    parts = text.split(",") if spec.kind == "weights" else [text]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(name, _describe(name, spec), text) from None
    if spec.kind == "weights":
        return tuple(values)
    if spec.kind == "int":
        if not values[0].is_integer():
            raise ParameterError(name, _describe(name, spec), text)
        return int(values[0])
    return values[0]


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

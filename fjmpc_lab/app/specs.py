"""What the lab lets a student change: one ``Control`` per quantity, with its slider range.

The ranges are the lab's (a slider needs a finite, useful span); each is inside the
engine's valid range in ``fjmpc_lab.params.SPECS``, whose labels and units are reused. A
value from a client outside its control's range is refused (``check_value``).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from fjmpc_lab.controllers import CONTROLLERS
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.params import SPECS, Spec, check_number
from fjmpc_lab.references import REFERENCES


class Control(NamedTuple):
    """One adjustable quantity: name, kind, range [lo, hi], slider step, label, hint."""

    name: str
    kind: str  # float, int, weights, choice, bool
    lo: float = 0.0
    hi: float = 0.0
    step: float = 0.0
    label: str = ""
    hint: str = ""
    choices: tuple[str, ...] = ()

    @property
    def spec(self) -> Spec:
        """The range as an engine ``Spec`` (for ``check_number``)."""
        return Spec(self.kind, self.lo, self.hi, label=self.label)  # type: ignore[arg-type]


def _label(name: str, fallback: str = "") -> str:
    s = SPECS.get(name)
    if s is None:
        return fallback
    return f"{s.label} [{s.unit}]" if s.unit and s.unit != "steps" else s.label


def _c(name: str, kind: str, lo: float, hi: float, step: float, hint: str, label: str = "") -> Control:
    return Control(name, kind, lo, hi, step, label or _label(name), hint)


CONTROLS: dict[str, Control] = {
    c.name: c
    for c in (
        # what runs
        Control(
            "controller",
            "choice",
            label="Controller",
            choices=tuple(CONTROLLERS),
            hint="motor-PD, singular perturbation (SP), or MPC on the full, slow or fast model",
        ),
        Control(
            "reference",
            "choice",
            label="Reference q_d",
            choices=tuple(REFERENCES),
            hint="desired link trajectory; step and septic go out and back, the chirp repeats",
        ),
        _c("amplitude", "float", -1.5, 1.5, 0.01, "amplitude of the reference", "Amplitude A [rad]"),
        # plant, eqs. (1)-(2)
        _c(
            "K",
            "float",
            10.0,
            3000.0,
            1.0,
            "elastic torque τ = K(θ − q); the paper's joint: 362",
            "Joint stiffness K [N·m/rad]",
        ),
        _c(
            "B",
            "float",
            0.05,
            5.0,
            0.001,
            "motor rotor inertia seen at the link; paper: 0.598",
            "Motor inertia B [kg·m²]",
        ),
        _c("M", "float", 0.1, 10.0, 0.01, "link and load inertia; paper: 1", "Link inertia M [kg·m²]"),
        _c(
            "tau_max",
            "float",
            1.0,
            400.0,
            1.0,
            "commands are clipped to ±τ_max; paper: 100",
            "Torque limit τ_max [N·m]",
        ),
        # SP torque loop (3)
        _c(
            "gamma_rf",
            "float",
            0.5,
            10.0,
            0.05,
            "inertia shaping: the motor appears B_d = B/γ_rf; K_T = γ_rf − 1",
            "Inertia shaping γ_rf = B·B_d⁻¹",
        ),
        _c(
            "zeta_f", "float", 0.0, 5.0, 0.05, "damping of the fast torque loop (sets ε·K_S)", "Torque-loop damping ζ_f"
        ),
        # outer loop
        _c(
            "omega_n", "float", 1.0, 80.0, 0.5, "link-side PD: K_q = (M + B_d)·ω_n²", "Outer-loop frequency ω_n [rad/s]"
        ),
        _c("zeta", "float", 0.05, 5.0, 0.05, "link-side PD: D_q = 2ζω_n(M + B_d)", "Outer-loop damping ζ"),
        # MPC (24)-(27)
        _c(
            "N_P", "int", 1, 200, 1, "steps of Ts predicted; cost (24) sums over them", "Prediction horizon N_P [steps]"
        ),
        _c("N_C", "int", 1, 50, 1, "free inputs; held after N_C (must be ≤ N_P)", "Control horizon N_C [steps]"),
        Control(
            "Q_y",
            "weights",
            0.0,
            1e9,
            label="Output weights Q_y",
            hint="comma-separated, one per MPC output (full: 3, slow and fast: 2)",
        ),
        Control("Q_u", "weights", 1e-12, 1e9, label="Input weight Q_u", hint="weight on the input U in (26)"),
        Control("solver", "choice", label="QP solver", hint="daqp: exact active set, built once; others via qpsolvers"),
        Control(
            "terminal_cost",
            "bool",
            label="Riccati terminal cost",
            hint="adds the discrete-Riccati cost on the last predicted state",
        ),
        Control(
            "slow_inertia",
            "choice",
            label="MPC-slow model inertia",
            choices=SPECS["slow_inertia"].choices,
            hint="shaped M + B_d, or natural M + B of eq. (20)",
        ),
        # run
        _c("speed", "float", 0.1, 10.0, 0.1, "simulated seconds per wall second", "Simulation speed [×]"),
        Control("max_speed", "bool", label="As fast as possible", hint="ignore the speed and run flat out"),
        Control("paused", "bool", label="Paused", hint="hold the loop; parameters can still change"),
        Control(
            "safety",
            "bool",
            label="Safety stop",
            hint="stop when |q̇| > 8 rad/s or |θ − q| > 0.5 rad (a diverged state always stops)",
        ),
        _c(
            "exaggeration",
            "float",
            1.0,
            100.0,
            1.0,
            "scene only: deflection θ − q drawn this many times larger",
            "Deflection exaggeration [×]",
        ),
        _c("m_p", "float", 0.1, 10.0, 0.1, "mass of the pendulum that strikes the link", "Pendulum mass m_p [kg]"),
        _c("release_angle", "float", 0.05, 1.5, 0.05, "how far the pendulum is pulled aside", "Release angle φ₀ [rad]"),
    )  # fmt: skip
}

#: gains each controller reads (the other gain controls are greyed out for it): each
#: registered class's ``uses``
USES: dict[str, frozenset[str]] = {name: cls.uses for name, cls in CONTROLLERS.items()}


def check_value(name: str, value: Any, choices: tuple[str, ...] | None = None) -> Any:
    """Return ``value`` checked against the control ``name``, else raise ParameterError.

    Parameters
    ----------
    name : str
        A key of ``CONTROLS``.
    value : Any
        What a client sent: any type, any size, NaN.
    choices : tuple of str, optional
        Options of a choice control known only at run time (the installed solvers).
    """
    c = CONTROLS.get(name)
    if c is None:
        raise ParameterError(str(name)[:40], "one of " + ", ".join(CONTROLS))
    if c.kind == "choice":
        opts = choices if choices is not None else c.choices
        if not isinstance(value, str) or value not in opts:
            raise ParameterError(name, "one of " + ", ".join(opts), _short(value))
        return value
    if c.kind == "bool":
        if not isinstance(value, bool):
            raise ParameterError(name, "true or false", _short(value))
        return value
    if c.kind == "weights":
        from fjmpc_lab.params import parse_value

        if isinstance(value, str):
            if len(value) > 200:
                raise ParameterError(name, "a short comma-separated list of numbers", _short(value))
            value = parse_value(name, value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = (value,)
        if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= 8:
            raise ParameterError(name, "1 to 8 numbers", _short(value))
        return tuple(check_number(name, w, c.spec) for w in value)
    v = check_number(name, value, c.spec)
    return int(v) if c.kind == "int" else v


def _short(value: Any) -> Any:
    text = repr(value)
    return value if len(text) <= 40 else text[:37] + "..."


def format_weights(w: tuple[float, ...]) -> str:
    """Weights as the text a student types: ``1, 0.005``."""
    return ", ".join(f"{x:g}" for x in w)


def is_finite_number(x: Any) -> bool:
    """True for a real, finite int or float (not bool)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

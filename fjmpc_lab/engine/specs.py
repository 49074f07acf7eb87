"""The parameter registry: one ``Spec`` per parameter, read by everything that takes one.

Each spec gives a parameter's kind, valid range, unit, the paper's symbol, label, hint,
default and, where the lab has a slider for it, the slider's range and step (inside the
valid range; a test checks it). ``check`` validates a value from Python, a JSON file or a
browser (``lab=True``: the slider's range), ``parse_value`` the text of ``--set
NAME=VALUE``; the bool words and the weight-list rule live only here. Values are SI.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from typing import Any, Literal, NamedTuple

from fjmpc_lab.errors import ParameterError

Kind = Literal["float", "int", "weights", "choice", "bool"]
MAX_WEIGHTS = 8  #: most entries of a weight list
TRUE_WORDS, FALSE_WORDS = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


class Spec(NamedTuple):
    """One parameter: kind, range [lo, hi] (lo excluded if ``lo_open``), unit, symbol, words, lab slider."""

    kind: Kind
    lo: float = 0.0
    hi: float = 0.0
    unit: str = ""
    label: str = ""
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    symbol: str = ""
    hint: str = ""
    default: Any = None
    slider: tuple[float, float, float] | None = None  #: the lab's (lo, hi, step)


def _f(
    lo: float,
    hi: float,
    unit: str,
    symbol: str,
    label: str,
    default: Any,
    hint: str = "",
    slider: tuple[float, float, float] | None = None,
    *,
    lo_open: bool = False,
    kind: Kind = "float",
) -> Spec:
    return Spec(kind, lo, hi, unit, label, lo_open, (), symbol, hint, default, slider)


SPECS: dict[str, Spec] = {
    # joint (eqs. 1-2)
    "M": _f(
        0.0,
        1e3,
        "kg·m²",
        "M",
        "Link inertia M",
        1.0,
        "link and load inertia; paper: 1",
        (0.1, 10.0, 0.01),
        lo_open=True,
    ),
    "B": _f(
        0.0,
        1e3,
        "kg·m²",
        "B",
        "Motor inertia B",
        0.598,
        "motor rotor inertia seen at the link; paper: 0.598",
        (0.05, 5.0, 0.001),
        lo_open=True,
    ),
    "K": _f(
        0.0,
        1e6,
        "N·m/rad",
        "K",
        "Joint stiffness K",
        362.0,
        "elastic torque τ = K(θ − q); the paper's joint: 362",
        (10.0, 3000.0, 1.0),
        lo_open=True,
    ),
    "tau_max": _f(
        0.0,
        1e4,
        "N·m",
        "τ_max",
        "Torque limit τ_max",
        100.0,
        "commands are clipped to ±τ_max; paper: 100",
        (1.0, 400.0, 1.0),
        lo_open=True,
    ),
    "Ts": _f(1e-5, 0.1, "s", "T_s", "Control period Ts", 1e-3, "input held over each period (zero-order hold)"),
    "d_q": _f(0.0, 1e3, "N·m·s/rad", "d_q", "Link viscous friction d_q", 0.0),
    "d_theta": _f(0.0, 1e3, "N·m·s/rad", "d_θ", "Motor viscous friction d_θ", 0.0),
    "mgl": _f(0.0, 1e4, "N·m", "mgl", "Link gravity torque m·g·l", 0.0),
    # controllers (Table I)
    "omega_n": _f(
        0.0,
        1e3,
        "rad/s",
        "ω_n",
        "Outer-loop frequency ω_n",
        15.0,
        "link-side PD: K_q = (M + B_d)·ω_n²",
        (1.0, 80.0, 0.5),
        lo_open=True,
    ),
    "zeta": _f(
        0.0,
        10.0,
        "",
        "ζ",
        "Outer-loop damping ζ",
        1.0,
        "link-side PD: D_q = 2ζω_n(M + B_d)",
        (0.05, 5.0, 0.05),
        lo_open=True,
    ),
    "gamma_rf": _f(
        0.1,
        100.0,
        "",
        "γ_rf",
        "Inertia shaping γ_rf = B·B_d⁻¹",
        1.0,
        "inertia shaping: the motor appears B_d = B/γ_rf; K_T = γ_rf − 1",
        (0.5, 10.0, 0.05),
    ),
    "zeta_f": _f(
        0.0,
        10.0,
        "",
        "ζ_f",
        "Torque-loop damping ζ_f",
        1.0,
        "damping of the fast torque loop (sets ε·K_S)",
        (0.0, 5.0, 0.05),
    ),
    "N_P": _f(
        1,
        500,
        "steps",
        "N_P",
        "Prediction horizon N_P",
        50,
        "steps of Ts predicted; cost (24) sums over them",
        (1, 200, 1),
        kind="int",
    ),
    "N_C": _f(
        1,
        500,
        "steps",
        "N_C",
        "Control horizon N_C",
        5,
        "free inputs; held after N_C (must be ≤ N_P)",
        (1, 50, 1),
        kind="int",
    ),
    "Q_y": _f(
        0.0,
        1e12,
        "",
        "Q_y",
        "Output weights Q_y",
        (1.0, 5e-3),
        "comma-separated, one per MPC output (full: 3, slow and fast: 2)",
        kind="weights",
    ),
    "Q_u": _f(1e-12, 1e12, "", "Q_u", "Input weight Q_u", (1.3,), "weight on the input U in (26)", kind="weights"),
    "solver": Spec(
        "choice",
        label="QP solver",
        default="daqp",
        hint="daqp: exact active set, built once; osqp: set up once, warm started; others via qpsolvers",
    ),
    "terminal_cost": Spec(
        "bool",
        label="Riccati terminal cost",
        default=True,
        hint="adds the discrete-Riccati cost on the last predicted state",
    ),
    "slow_inertia": Spec(
        "choice",
        label="MPC-slow model inertia",
        choices=("natural", "shaped"),
        default="natural",
        hint="natural M + B of eq. (20), or the shaped M + B_d of its SP loop",
    ),
    # the paper's literal forms, one switch each (README "Model notes")
    "preview": Spec(
        "bool",
        label="Reference preview",
        default=True,
        hint="MPC-slow and MPC-full: the reference rows over the horizon; off: the current row held",
    ),
    "fast_rate": Spec(
        "choice",
        label="MPC-fast rate τ̇_fast",
        choices=("corrected", "literal"),
        default="corrected",
        symbol="τ̇_fast",
        hint="corrected: τ̇ − τ̇_slow; literal: τ̇ as eq. (16) is printed",
    ),
    "full_outputs": Spec(
        "choice",
        label="MPC-full third output",
        choices=("tau", "dtheta"),
        default="tau",
        hint="Q_y weighs y = [q, q̇, τ] (tau) or y = [q, q̇, θ̇] (dtheta)",
    ),
    "full_ref": Spec(
        "choice",
        label="MPC-full reference",
        choices=("consistent", "quasistatic"),
        default="consistent",
        hint="consistent: θ_ref, θ̇_ref, τ_ref from the joint's inverse dynamics along q_d; "
        "quasistatic: θ̇_ref = q̇_d, no gravity (the form before)",
    ),
    "K_O": _f(
        0.0,
        1e4,
        "1/s",
        "K_O",
        "MPC-fast τ_ext observer gain K_O",
        0.0,
        "0: eq. (14) as printed, τ_ext left out; > 0: τ_ext estimated from the link's momentum",
        (0.0, 300.0, 10.0),
    ),
    # what runs
    "controller": Spec(
        "choice",
        label="Controller",
        default="mpc-fast",
        hint="motor-PD, singular perturbation (SP), or MPC on the full, slow or fast model",
    ),
    "reference": Spec(
        "choice",
        label="Reference q_d",
        default="septic",
        hint="desired link trajectory; step, septic go out and back, the chirp sweeps up and down",
    ),
    "amplitude": _f(-10.0, 10.0, "rad", "A", "Amplitude A", None, "amplitude of the reference", (-1.5, 1.5, 0.01)),
    "duration": _f(0.0, 3600.0, "s", "", "Duration", None, "simulated time", lo_open=True),
    "time": _f(0.0, 3600.0, "s", "t", "Time", None, "an instant or interval of a reference"),
    "frequency": _f(0.0, 100.0, "Hz", "f", "Frequency", None, "of a sine or chirp reference"),
    # safety envelope
    "safety": Spec(
        "bool",
        label="Safety stop",
        default=True,
        hint="stop the run when the joint leaves the envelope of the stop rule (a diverged state always stops)",
    ),
    "stop": Spec(
        "choice",
        label="Safety stop rule",
        choices=("velocity", "torque", "deflection", "off"),
        default="velocity",
        hint="velocity: |q̇| > 8 rad/s; torque: also |τ| > τ_stop (the drive's τ_max); "
        "deflection: also |θ − q| > 0.5 rad",
    ),
    "dq_max": _f(0.0, 1e3, "rad/s", "", "Safety: link speed |q̇| limit", 8.0, lo_open=True),
    "deflection_max": _f(0.0, 10.0, "rad", "", "Safety: deflection |θ − q| limit", 0.5, lo_open=True),
    "tau_stop": _f(
        0.0,
        1e4,
        "N·m",
        "τ_stop",
        "Safety: joint torque |τ| limit",
        None,
        "the torque rule's limit; unset: the drive's τ_max",
        (1.0, 400.0, 1.0),
        lo_open=True,
    ),
    # the pendulum impact (Fig. 9)
    "disturbance": Spec(
        "choice",
        label="Disturbance",
        choices=("none", "impact", "push", "wall"),
        default="none",
        hint="impact: the pendulum strikes the link at t_impact (Fig. 9); push: a known torque "
        "τ_push from t_push; wall: a wall at q_wall to press against (Sec. IV-C)",
    ),
    # the interaction of Sec. IV-C (fjmpc_lab.engine.environment)
    "tau_push": _f(
        -1e3, 1e3, "N·m", "τ_push", "Push torque τ_push", 10.0, "known external torque on the link", (-50.0, 50.0, 0.5)
    ),
    "t_push": _f(0.0, 3600.0, "s", "", "Push from", 0.5),
    "t_release": _f(0.0, 3600.0, "s", "", "Push until", 3600.0, lo_open=True),
    "q_wall": _f(
        -3.0, 3.0, "rad", "q_wall", "Wall angle q_wall", 0.2, "the link touches it there (≠ 0)", (0.02, 1.5, 0.01)
    ),
    "k_wall": _f(0.0, 1e6, "N·m/rad", "k_wall", "Wall stiffness k_wall", 1e4, "", (100.0, 1e5, 100.0), lo_open=True),
    "push": Spec(
        "bool",
        label="Push the link",
        default=False,
        hint="on: τ_push acts on the link from now; off: it is let go (the lab's Interaction folder)",
    ),
    "wall": Spec("bool", label="Wall", default=False, hint="on: a wall at q_wall to press against (Sec. IV-C)"),
    "d_wall": _f(0.0, 1e4, "N·m·s/rad", "d_wall", "Wall damping d_wall", 10.0),
    "m_p": _f(
        0.0,
        100.0,
        "kg",
        "m_p",
        "Pendulum mass m_p",
        1.0,
        "mass of the pendulum that strikes the link",
        (0.1, 10.0, 0.1),
        lo_open=True,
    ),
    "l_p": _f(0.0, 10.0, "m", "l_p", "Pendulum arm l_p", 0.5, lo_open=True),
    # at most 3 rad (172°), not π: released upright at φ₀ = π the pendulum balances and never
    # swings (swing_time = ∞), near π its swing time grows as ln(1/(π − φ₀)) and sin²(φ₀/2)
    # rounds to 1 (∞ again) within 1e-8 of π; from 3 rad it swings in 0.91 s (l_p = 0.5 m)
    "release_angle": _f(
        0.0, 3.0, "rad", "φ₀", "Release angle φ₀", 0.6, "how far the pendulum is pulled aside", (0.05, 1.5, 0.05)
    ),
    "restitution": _f(0.0, 1.0, "", "e", "Restitution", 0.5),
    "t_impact": _f(0.0, 3600.0, "s", "", "Impact time", 0.5),
    "contact": _f(1e-4, 1.0, "s", "", "Contact duration", 0.01),
    # the lab's run and view
    "speed": _f(
        0.0,
        100.0,
        "×",
        "",
        "Simulation speed",
        1.0,
        "simulated seconds per wall second",
        (0.1, 10.0, 0.1),
        lo_open=True,
    ),
    "max_speed": Spec("bool", label="As fast as possible", default=False, hint="ignore the speed and run flat out"),
    "paused": Spec("bool", label="Paused", default=False, hint="hold the loop; parameters can still change"),
    "plot_window": _f(
        0.0,
        3600.0,
        "s",
        "",
        "Plot window",
        5.0,
        "seconds of history the time plots show (30 s kept)",
        (1.0, 30.0, 1.0),
        lo_open=True,
    ),
    "plot_back": _f(
        0.0,
        3600.0,
        "s",
        "",
        "Plots: scrolled back",
        0.0,
        "how far before now the plots' window ends (scroll back while paused); 0 = now",
        (0.0, 29.0, 0.5),
    ),
    "torque_view": Spec(
        "choice",
        label="Torque plot",
        choices=("limits", "components"),
        default="limits",
        hint="limits: τ_m against ±τ_max; components: τ_m,slow and τ_m,fast alone, autoscaled",
    ),
    "exaggeration": _f(
        1.0,
        1e3,
        "×",
        "",
        "Deflection exaggeration",
        10.0,
        "scene only: deflection θ − q drawn this many times larger",
        (1.0, 100.0, 1.0),
    ),
    # the lab's compare mode: one checkbox per controller run beside the selected one
    "compare": Spec(
        "bool",
        label="Compare",
        default=False,
        hint="run beside the selected controller: the same reference, plant, sensors, pendulum and clock",
    ),
    # realism (fjmpc_lab.engine.realism): the true plant, what the controller measures, the impact
    "realism": Spec(
        "choice",
        label="Realism preset",
        choices=("ideal", "hardware", "fitted"),
        default="ideal",
        hint="ideal: the plant is the model, sensors exact; hardware: the physically argued preset; "
        "fitted: hardware with the gap's effects fitted to the paper's Table II (not argued)",
    ),
    "plant.M": _f(
        0.0, 1e3, "kg·m²", "M", "True link inertia M", None, "the plant's own; unset: the model's M", lo_open=True
    ),
    "plant.B": _f(
        0.0, 1e3, "kg·m²", "B", "True motor inertia B", None, "the plant's own; unset: the model's B", lo_open=True
    ),
    "plant.K": _f(
        0.0,
        1e6,
        "N·m/rad",
        "K",
        "True joint stiffness K",
        None,
        "the plant's own (e.g. the identified K was off); unset: the model's K",
        lo_open=True,
    ),
    "plant.d_q": _f(0.0, 1e3, "N·m·s/rad", "d_q", "True link viscous friction d_q", None, "unset: the model's d_q"),
    "plant.d_theta": _f(
        0.0,
        1e3,
        "N·m·s/rad",
        "d_θ",
        "True motor viscous friction d_θ",
        None,
        "gear friction, motor side; unset: the model's d_θ",
        (0.0, 5.0, 0.05),
    ),
    "plant.mgl": _f(0.0, 1e4, "N·m", "mgl", "True link gravity torque m·g·l", None, "unset: the model's mgl"),
    "plant.coulomb": _f(
        0.0,
        1e3,
        "N·m",
        "τ_c",
        "Motor Coulomb friction τ_c",
        0.0,
        "gear friction, motor side: τ_c·tanh(θ̇/v_s), v_s = 0.01 rad/s",
        (0.0, 10.0, 0.1),
    ),
    "plant.stiction": Spec(
        "bool",
        label="Gear stiction (LuGre)",
        default=False,
        hint="the gear sticks: a LuGre-type friction with breakaway 1.5·τ_c, a Stribeck curve and a "
        "load-dependent level (engine/friction.py) in place of τ_c·tanh(θ̇/v_s)",
    ),
    "plant.mu_load": _f(
        0.0,
        1.0,
        "",
        "μ_L",
        "Load friction μ_L",
        0.05,
        "with stiction: the gear's friction level grows by μ_L·|τ| (harmonic drives: a few per cent)",
        (0.0, 0.3, 0.01),
    ),
    "plant.link_mode": _f(
        0.0,
        1e3,
        "Hz",
        "f_s",
        "Link structural mode f_s",
        0.0,
        "a bending mode of the link (hub held), the load a share of M on a spring beyond the "
        "link encoder; 0: a rigid link; single runs only",
        (0.0, 60.0, 0.5),
    ),
    "plant.link_share": _f(
        0.0,
        1.0,
        "",
        "ρ",
        "Link share beyond the mode ρ",
        0.5,
        "the part of M that moves with the structural mode (the rest is the hub)",
        (0.05, 0.95, 0.05),
        lo_open=True,
    ),
    "plant.link_zeta": _f(
        0.0, 1.0, "", "ζ_s", "Link mode damping ζ_s", 0.02, "of the structural mode (metal structures: 0.01-0.05)"
    ),
    "sensor.encoder_bits": _f(
        0,
        32,
        "bits",
        "",
        "Encoder resolution",
        0,
        "counts 2^bits per revolution (link side, both encoders); 0: exact positions, "
        "else velocities by backward differences",
        (0, 24, 1),
        kind="int",
    ),
    "sensor.tau_noise": _f(
        0.0,
        1e3,
        "N·m",
        "σ_τ",
        "Torque sensor noise σ_τ",
        0.0,
        "standard deviation of the torque sensor's white noise",
        (0.0, 2.0, 0.01),
    ),
    "sensor.tau_offset": _f(
        -1e3, 1e3, "N·m", "", "Torque sensor offset", 0.0, "constant error of the zero", (-2.0, 2.0, 0.01)
    ),
    "sensor.dtau": Spec(
        "choice",
        label="τ̇ measured by",
        choices=("exact", "difference", "filtered"),
        default="exact",
        symbol="τ̇",
        hint="exact: K(θ̇ − q̇) of the true plant; difference: of measured τ over Ts; "
        "filtered: that difference through a first-order low-pass",
    ),
    "sensor.dtau_cutoff": _f(
        0.0,
        1e5,
        "Hz",
        "f_c",
        "τ̇ filter cutoff f_c",
        50.0,
        "cutoff of the first-order low-pass on the differenced τ",
        (1.0, 500.0, 1.0),
        lo_open=True,
    ),
    "sensor.tau_cutoff": _f(
        0.0,
        1e5,
        "Hz",
        "f_τ",
        "Torque sensor bandwidth f_τ",
        0.0,
        "first-order low-pass of the torque sensor and its amplifier; 0: unlimited",
        (0.0, 1000.0, 10.0),
    ),
    "sensor.q_from": Spec(
        "choice",
        label="Link position from",
        choices=("encoder", "torque"),
        default="encoder",
        hint="encoder: a link-side encoder; torque: q = θ − τ/K, q̇ = θ̇ − τ̇/K from the motor encoder, "
        "the torque sensor and the model's K",
    ),
    "sensor.delay": _f(
        0,
        100,
        "steps",
        "",
        "Computation delay",
        0,
        "whole periods between the measurement and the torque it yields",
        (0, 5, 1),
        kind="int",
    ),
    "seed": _f(0, 2**32 - 1, "", "", "Noise seed", 0, "same seed, same noise, same run", (0, 1000, 1), kind="int"),
    # the lab's model errors: the true plant's K, B, M as the model's × (1 + error/100)
    **{
        f"error.{p}": _f(
            -90.0,
            900.0,
            "%",
            "",
            f"True {p} vs model",
            0.0,
            f"the plant's {p} is the model's × (1 + this/100); the controllers keep the model's",
            (-50.0, 50.0, 0.5),
        )
        for p in ("K", "B", "M")
    },
    "impact": Spec(
        "choice",
        label="Impact model",
        choices=("pulse", "collision"),
        default="pulse",
        hint="pulse: a prescribed half-sine torque, the same for every controller; collision: the "
        "pendulum is a body that strikes the link through a Hunt–Crossley contact",
    ),
    "contact_stiffness": _f(
        0.0,
        1e12,
        "N/m^1.5",
        "k",
        "Contact stiffness k",
        1e6,
        "Hunt–Crossley contact force k·δ^1.5·(1 + 8(1 − e)/(5e)·δ̇/δ̇_in)",
        lo_open=True,
    ),
}


def _range(spec: Spec, lab: bool) -> tuple[float, float, bool]:
    if lab and spec.slider:
        return spec.slider[0], spec.slider[1], False
    return spec.lo, spec.hi, spec.lo_open


def describe(spec: Spec, *, lab: bool = False, choices: tuple[str, ...] | None = None) -> str:
    """What a valid value of ``spec`` is, as the end of "parameter 'X' must be …"."""
    if spec.kind == "bool":
        return "true or false"
    if spec.kind == "choice":
        return "one of " + ", ".join(choices if choices is not None else spec.choices)
    lo, hi, lo_open = _range(spec, lab)
    unit = f" {spec.unit}" if spec.unit and spec.unit != "steps" else ""
    what = {"int": "an integer in ", "float": "a number in ", "weights": "a list of numbers, each in "}[spec.kind]
    extra = f" (1 to {MAX_WEIGHTS} entries)" if spec.kind == "weights" else ""
    return f"{what}{'(' if lo_open else '['}{lo:g}, {hi:g}]{unit}{extra}"


def _short(value: Any) -> Any:
    text = repr(value)
    return value if len(text) <= 40 else text[:37] + "..."


def check_number(name: str, value: Any, spec: Spec | None = None, *, lab: bool = False) -> float:
    """``value`` as a float in the range of ``spec`` (default ``SPECS[name]``), else ParameterError."""
    spec = spec or SPECS[name]
    lo, hi, lo_open = _range(spec, lab)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, describe(spec, lab=lab), _short(value))
    v = float(value)
    if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi or (spec.kind == "int" and v != int(v)):
        raise ParameterError(name, describe(spec, lab=lab), _short(value))
    return v


def check(name: str, value: Any, *, lab: bool = False, choices: tuple[str, ...] | None = None) -> Any:
    """``value`` checked against ``SPECS[name]`` and typed (int, float, tuple, bool, str).

    Args:
        name: a key of ``SPECS``.
        value: what a caller, a file or a browser gave: any type, any size, NaN; for
            weights also the text a student types (``"1, 5e-3"``).
        lab: check against the lab's slider range rather than the engine's range.
        choices: the options of a choice known only at run time (controllers, solvers).

    Raises:
        ParameterError: one line naming ``name`` and what is allowed.
    """
    spec = SPECS.get(name)
    if spec is None:
        raise ParameterError(str(name)[:40], "one of " + ", ".join(SPECS))
    if spec.kind == "choice":
        opts = choices if choices is not None else spec.choices
        if not isinstance(value, str) or (opts and value not in opts):
            raise ParameterError(name, describe(spec, choices=opts), _short(value))
        return value
    if spec.kind == "bool":
        if not isinstance(value, bool):  # never bool(""), bool("false"): only true or false
            raise ParameterError(name, "true or false", _short(value))
        return value
    if spec.kind == "weights":
        if isinstance(value, str):
            if len(value) > 200:
                raise ParameterError(name, "a short comma-separated list of numbers", _short(value))
            value = parse_value(name, value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = (value,)
        if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_WEIGHTS:
            raise ParameterError(name, describe(spec), _short(value))
        return tuple(check_number(name, w, spec, lab=lab) for w in value)
    v = check_number(name, value, spec, lab=lab)
    return int(v) if spec.kind == "int" else v


def nearest(name: str, allowed: Iterable[str]) -> str | None:
    """The known name ``name`` most likely mistyped: the same but for case, else the closest, else None."""
    allowed = tuple(allowed)
    folded = {a.casefold(): a for a in allowed}  # plant.k: plant.K, which difflib (case-blind) ranks below plant.M
    if name.casefold() in folded:
        return folded[name.casefold()]
    near = difflib.get_close_matches(name, allowed, n=1)
    return near[0] if near else None


def parse_bool(name: str, text: str) -> bool:
    """``true/yes/on/1`` or ``false/no/off/0`` (any case), else ParameterError."""
    low = text.strip().lower()
    if low in TRUE_WORDS or low in FALSE_WORDS:
        return low in TRUE_WORDS
    raise ParameterError(name, "true or false (on/off, yes/no, 1/0)", text)


def parse_value(name: str, text: str) -> Any:
    """Turn the text of ``--set NAME=TEXT`` into a value of that parameter's kind (unchecked range)."""
    spec = SPECS.get(name)
    if spec is None:
        raise ParameterError("--set", "NAME=VALUE with NAME one of " + ", ".join(SPECS), name)
    text = text.strip()
    if spec.kind == "bool":
        return parse_bool(name, text)
    if spec.kind == "choice":
        return text
    parts = text.split(",") if spec.kind == "weights" else [text]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(name, describe(spec), _short(text)) from None
    if spec.kind == "weights":
        return tuple(values)
    if spec.kind == "int":
        if not values[0].is_integer():
            raise ParameterError(name, describe(spec), text)
        return int(values[0])
    return values[0]


__all__ = ["MAX_WEIGHTS", "SPECS", "Spec", "check", "check_number", "describe", "nearest", "parse_bool", "parse_value"]

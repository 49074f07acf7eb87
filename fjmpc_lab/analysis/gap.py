"""The hardware gap: which bounded physical effect could make our chirp errors the paper's.

The paper's Table II gives five chirp position RMSEs (0.080-0.19 rad) and velocity RMSEs whose
ratio to them is 9.6-16 s⁻¹. The ideal twin and the argued ``hardware`` preset give MPC-fast
0.016 rad and MPC-full 0.002-0.004 rad, and ratios of 18-23 s⁻¹. ``EFFECTS`` are the candidate
causes, each set at the end of the range argued for it (``Effect.argument``), applied one at a
time on top of the ``hardware`` preset and then all together; ``table()`` runs them. ``fit()``
then fits the effects' values within those ranges to Table II by least squares (the residuals
are log(ours/paper) of the ten RMSEs) and gives the ``fitted`` preset, stored with its
residuals in ``fjmpc_lab/engine/fitted.json`` (``fjmpc-lab reproduce gap --fit`` rewrites it).
The fitted preset is a fit, not an argument: it says how close bounded physics can come.

The held reference (``preview = false``) is a row of its own: not physics, but the one reading
of the paper's ŷ_ref that it leaves open (its MPC-full "phase shift").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjmpc_lab.analysis.claims import FIVE, PAPER, run_scenario
from fjmpc_lab.engine.realism import FITTED_JSON, stored_fit


@dataclass(frozen=True)
class Effect:
    """A candidate cause: its settings at the end of its argued range, and the argument."""

    key: str
    label: str
    settings: Mapping[str, Any]
    argument: str


#: the candidates, each at the far end of its range (module doc); ``impact = pulse`` where the
#: pendulum collision's stepper cannot carry the effect's state (the chirp has no impact)
EFFECTS: tuple[Effect, ...] = (
    Effect(
        "stiction",
        "gear sticks; τ_c = 6 N·m, μ_L = 0.25",
        {"impact": "pulse", "plant.stiction": True, "plant.coulomb": 6.0, "plant.mu_load": 0.25},
        "harmonic-drive starting torques of 2-6 N·m at a 100:1 output (the preset takes 2); a "
        "load-dependent part of up to a quarter of |τ|, the 'tens of N·m' near 95 N·m of a cold or worn gear",
    ),
    Effect(
        "tau_bandwidth",
        "torque sensor bandwidth 100 Hz",
        {"sensor.tau_cutoff": 100.0},
        "strain-gauge bridge amplifiers of joint torque sensors pass 0.1-several kHz; 100 Hz is the "
        "slowest that would still be sold for a 1 kHz torque loop",
    ),
    Effect(
        "link_mode",
        "link structural mode 10 Hz",
        {"impact": "pulse", "plant.link_mode": 10.0},
        "a link of 1 kg·m² with its pendulum-like load, half of the inertia beyond the bending "
        "spring, ζ_s = 0.02; the first structural modes of lightweight arms with a payload lie at 10-30 Hz",
    ),
    Effect(
        "q_from_torque",
        "q = θ − τ/K from the motor side",
        {"sensor.q_from": "torque"},
        "a joint without a link encoder fine enough for control: the link position from the motor "
        "encoder and the torque sensor, with the model's K (362) against the plant's (344)",
    ),
    Effect(
        "delay",
        "computation delay 3 periods",
        {"sensor.delay": 3},
        "the preset's one period, plus two of communication on a field bus (3 ms at most at 1 kHz)",
    ),
    Effect(
        "amplitude",
        "chirp amplitude 0.26 rad",
        {"amplitude": 0.26},
        "the paper gives no amplitude; 0.15 rad puts q̇_d's peak at 3.8 rad/s below SP's "
        "4.7 rad/s of Fig. 8, 0.26 rad is the step's height, the most the test bed is shown to move",
    ),
)
HELD = Effect(
    "held_reference",
    "held reference (preview = false), not physics",
    {"preview": False},
    "the paper never defines ŷ_ref over the horizon; holding it is the other reading",
)

#: the fit's parameters: (registry name, low, high, scale): the range of each effect above, with
#: "log" for a bandwidth (its effect goes as 1/f); the sensor delay stays the preset's 1 (an integer)
FIT_PARAMETERS: tuple[tuple[str, float, float, str], ...] = (
    ("plant.coulomb", 2.0, 6.0, "lin"),
    ("plant.mu_load", 0.0, 0.25, "lin"),
    ("sensor.tau_cutoff", 100.0, 2000.0, "log"),
    ("plant.link_mode", 10.0, 60.0, "lin"),
    ("plant.K", 0.9 * 362.0, 362.0, "lin"),
)
#: what the fitted preset sets beyond the fit's parameters: the gear sticks, and the impact is
#: the pulse (the pendulum collision's stepper has neither the bristle nor the load state)
FIT_FIXED: dict[str, Any] = {"plant.stiction": True, "impact": "pulse"}


Errors = dict[str, tuple[float, float]]  #: per controller (position RMSE [rad], velocity RMSE [rad/s])


def chirp_errors(realism: str, settings: Mapping[str, Any]) -> Errors:
    """The five controllers' chirp RMSEs under ``realism`` with ``settings`` (registry names)."""
    out = {}
    for c in FIVE:
        m = run_scenario(c, "chirp", realism, **settings).metrics
        out[c] = (float(m["pos_rmse"]), float(m["vel_rmse"]))
    return out


def residuals(errors: Errors) -> np.ndarray:
    """log(ours/paper) of the five position and then the five velocity RMSEs."""
    pos = [math.log(errors[c][0] / PAPER[c][0]) for c in FIVE]
    vel = [math.log(errors[c][1] / PAPER[c][1]) for c in FIVE]
    return np.array(pos + vel)


def cost(errors: Errors) -> float:
    """RMS of ``residuals``: 0 is Table II exactly, 0.69 a factor of two throughout."""
    r = residuals(errors)
    return float(np.sqrt(np.mean(r**2)))


@dataclass(frozen=True)
class GapRow:
    """One row of the table: what was applied, and the five controllers' chirp errors."""

    label: str
    settings: Mapping[str, Any]
    errors: Errors
    realism: str = "hardware"

    @property
    def cost(self) -> float:
        return cost(self.errors)


def table(progress: Callable[[], None] | None = None) -> list[GapRow]:
    """Ideal, hardware, each effect alone on the hardware preset, all of them, and the held reference."""
    tick = progress or (lambda: None)

    def row(label: str, settings: Mapping[str, Any], realism: str = "hardware") -> GapRow:
        r = GapRow(label, settings, chirp_errors(realism, settings), realism)
        tick()
        return r

    rows = [row("ideal twin", {}, "ideal"), row("hardware preset (argued)", {})]
    rows += [row(f"hardware + {e.label}", e.settings) for e in EFFECTS]
    every: dict[str, Any] = {}
    for e in EFFECTS:
        every.update(e.settings)
    rows.append(row("hardware + all of them", every))
    rows.append(row(f"hardware + {HELD.label}", HELD.settings))
    rows.append(row("hardware + all of them + held reference", {**every, **HELD.settings}))
    return rows


def _value(u: float, lo: float, hi: float, scale: str) -> float:
    """The parameter at u ∈ [0, 1] of its range."""
    return lo * (hi / lo) ** u if scale == "log" else lo + u * (hi - lo)


def fitted_settings(u: np.ndarray, q_from: str) -> dict[str, Any]:
    """The fitted preset's settings beyond ``hardware`` at the fit's normalised point u."""
    s: dict[str, Any] = dict(FIT_FIXED)
    for ui, (name, lo, hi, scale) in zip(u, FIT_PARAMETERS, strict=True):
        s[name] = round(_value(float(ui), lo, hi, scale), 4)
    s["sensor.q_from"] = q_from
    return s


@dataclass
class Fit:
    """The least-squares fit of ``FIT_PARAMETERS`` (and the choice of ``sensor.q_from``) to Table II."""

    settings: dict[str, Any]
    errors: Errors
    evaluations: int
    tried: dict[str, float] = field(default_factory=dict)  #: each q_from's best cost

    @property
    def cost(self) -> float:
        return cost(self.errors)

    def as_json(self) -> dict[str, Any]:
        res = residuals(self.errors)
        return {
            "about": "the fitted realism preset: the hardware preset with these values, fitted by least "
            "squares to the paper's Table II within the ranges of fjmpc_lab/analysis/gap.py "
            "(fjmpc-lab reproduce gap --fit); a fit, not an argument",
            "settings": self.settings,
            "paper": {c: list(PAPER[c]) for c in FIVE},
            "fitted": {c: list(self.errors[c]) for c in FIVE},
            "residuals_log": {
                "position": {c: round(float(res[i]), 4) for i, c in enumerate(FIVE)},
                "velocity": {c: round(float(res[5 + i]), 4) for i, c in enumerate(FIVE)},
            },
            "cost_rms_log": round(self.cost, 4),
            "cost_by_q_from": {k: round(v, 4) for k, v in self.tried.items()},
            "ranges": {n: [lo, hi, scale] for n, lo, hi, scale in FIT_PARAMETERS},
            "evaluations": self.evaluations,
        }


def _fit_one(q_from: str, max_nfev: int) -> tuple[Fit, int]:
    """The least-squares fit of the normalised parameters for one ``sensor.q_from``: its best
    point evaluated, and the number of evaluations."""
    from scipy.optimize import least_squares

    seen: dict[tuple[float, ...], Errors] = {}

    def res(u: np.ndarray) -> np.ndarray:
        key = tuple(float(v) for v in np.round(u, 6))
        if key not in seen:
            seen[key] = chirp_errors("hardware", fitted_settings(np.array(key), q_from))
        return residuals(seen[key])

    least_squares(res, np.full(len(FIT_PARAMETERS), 0.5), bounds=(0.0, 1.0), diff_step=0.05, max_nfev=max_nfev)
    key = min(seen, key=lambda k: cost(seen[k]))  # a bounded step can end above an earlier point
    return Fit(fitted_settings(np.array(key), q_from), seen[key], len(seen)), len(seen)


def fit(max_nfev: int = 6) -> Fit:
    """Least squares (scipy's trust-region reflective within the ranges, forward differences of
    5 % of a range) once for each ``sensor.q_from``, the two in two processes; the better is the fit.

    ``max_nfev`` bounds the iterations (each costs 1 + 5 chirp sets of ~8 s): the residuals'
    steps (a safety stop, a saturation) make a finer search meaningless."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=2) as pool:
        done = list(pool.map(_fit_one, ("encoder", "torque"), (max_nfev, max_nfev)))
    best = min((f for f, _ in done), key=lambda f: f.cost)
    best.evaluations = sum(n for _, n in done)
    best.tried = {f.settings["sensor.q_from"]: f.cost for f, _ in done}
    return best


def load_fitted() -> dict[str, Any]:
    """The stored fit (``realism.FITTED_JSON``), the one the fitted preset is made from."""
    return stored_fit()


def _cells(e: Errors) -> list[str]:
    return [f"{e[c][0]:.4f}" for c in FIVE]


def _ratios(e: Errors) -> str:
    r = [e[c][1] / e[c][0] for c in FIVE]
    return f"{min(r):.1f}–{max(r):.1f}"


def markdown(rows: list[GapRow], fitted: Mapping[str, Any] | None = None) -> str:
    """The table of ``rows`` (and the stored fit) as Markdown."""
    paper: Errors = {c: PAPER[c] for c in FIVE}
    head = "| case | " + " | ".join(FIVE) + " | vel/pos [1/s] | log error (RMS) |"
    lines = [
        "# The hardware gap: chirp RMSE [rad] of each candidate effect (fjmpc-lab reproduce gap)",
        "",
        "Each effect at the far end of its argued range, alone on the hardware preset, then all together.",
        "The last column is the RMS of log(ours/paper) over the ten RMSEs of Table II (0: the paper's).",
        "",
        head,
        "|" + "---|" * (len(FIVE) + 3),
        "| **paper (Table II)** | " + " | ".join(_cells(paper)) + f" | {_ratios(paper)} | 0 |",
    ]
    lines += [
        f"| {r.label} | " + " | ".join(_cells(r.errors)) + f" | {_ratios(r.errors)} | {r.cost:.2f} |" for r in rows
    ]
    if fitted is not None:
        e = {c: tuple(v) for c, v in fitted["fitted"].items()}
        lines.append(
            "| **fitted preset** (least squares, `--realism fitted`) | "
            + " | ".join(_cells(e))  # type: ignore[arg-type]
            + f" | {_ratios(e)} | {fitted['cost_rms_log']:.2f} |"  # type: ignore[arg-type]
        )
        lines += ["", "The fitted preset: the hardware preset with", ""]
        lines += [f"- `{k}` = {v}" for k, v in fitted["settings"].items()]
        lines += ["", "Its residuals, log(ours/paper):", "", "| | " + " | ".join(FIVE) + " |", "|" + "---|" * 6]
        for what in ("position", "velocity"):
            r = fitted["residuals_log"][what]
            lines.append(f"| {what} | " + " | ".join(f"{r[c]:+.2f}" for c in FIVE) + " |")
    lines += ["", "The effects' ranges:", ""]
    lines += [f"- **{e.label}**: {e.argument}." for e in (*EFFECTS, HELD)]
    return "\n".join(lines) + "\n"


__all__ = [
    "EFFECTS",
    "FITTED_JSON",
    "FIT_PARAMETERS",
    "HELD",
    "Effect",
    "Fit",
    "GapRow",
    "chirp_errors",
    "cost",
    "fit",
    "fitted_settings",
    "load_fitted",
    "markdown",
    "residuals",
    "table",
]

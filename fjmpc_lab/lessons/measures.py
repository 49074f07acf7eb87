"""What a lesson step measures: quantities read from a ``LabSession``'s own data after a run.

Every measure reads a run's record (``Source``: a ``LabSession`` as it is, or the
``runner.Record`` a lesson takes at a run's end): the history's rows with ``t_from`` ≤ t ≤
``t_to`` (the columns of ``CSV_COLUMNS``), the safety stop, or the controller and plant that
ran (the eigen measures). Units SI.

======================  ======  =================================================================
name                    unit    what
======================  ======  =================================================================
pos_rmse                rad     √mean((q − q_d)²)
vel_rmse                rad/s   √mean((q̇ − q̇_d)²)
mean_abs_error          rad     mean |q − q_d| (Fig. 5's criterion: SP invalid above 0.26 rad)
max_abs_q               rad     max |q|
max_abs_dq              rad/s   max |q̇|
max_abs_deflection      rad     max |θ − q|
max_abs_tau_m_cmd       N·m     max |τ_m,cmd| (the command before the drive's limit)
max_abs_tau_m_slow      N·m     max |τ_m,slow|
max_abs_tau_m_fast      N·m     max |τ_m,fast|
clipped_fraction        1       share of steps with |τ_m,cmd| > τ_max (1 + 1e-9): commands the drive clipped
saturated_fraction      1       share of steps with the applied |τ_m| ≥ τ_max (1 − 1e-9): at the limit
overshoot_pct           %       max of q past the final q_d, in % of the step from q's start to it
settling_time           s       when q entered the final q_d's 2 % band for good (inf: never)
deflection_hz           Hz      oscillation frequency of θ − q, from the zero crossings of its rate
q_hz                    Hz      the same of q
stiffness_from_hz       N·m/rad K read from θ − q's frequency f: (2πf)² / (1/M + 1/B), M, B the model's
link_stiffness          N·m/rad the stiffness the link shows: mean τ_ext / mean (q − q_d)
safety_stop             yes/no  the safety envelope stopped the run
safety_stop_t           s       time of the safety stop (inf when none)
eigen_coupling          1       coupling of the closed loop vs the ideal time scales (``eigen``)
eigen_separated         yes/no  the eigen verdict "separated" (sp, mpc-slow, mpc-fast)
spectral_radius         1       max |z| of the closed loop (controller on the true plant, at rest)
======================  ======  =================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from fjmpc_lab.engine.schema import CSV_INDEX
from fjmpc_lab.errors import FjmpcLabError

if TYPE_CHECKING:
    from fjmpc_lab.analysis.eigen import Separation
    from fjmpc_lab.engine.controllers import Controller
    from fjmpc_lab.engine.params import Gains, JointParams
    from fjmpc_lab.engine.realism import Realism
    from fjmpc_lab.engine.safety import SafetyStop
    from fjmpc_lab.session.lab_session import LabSession

SETTLE_BAND = 0.02  #: settling band, a share of the step size
SAT_TOL = 1e-9  #: relative: a bounded QP's command may pass τ_max by rounding (100.00000000000003)
MIN_CROSSINGS = 4  #: zero crossings needed to read a frequency (1.5 periods)


class MeasureError(FjmpcLabError, ValueError):
    """The session holds no data a measure can read (e.g. not run since setting up)."""


class Source(Protocol):
    """What a measure reads besides the rows: the model, gains and controller that ran, the true
    plant, the safety stop (a ``LabSession``, or a ``runner.Record`` of one run)."""

    @property
    def joint(self) -> JointParams: ...
    @property
    def gains(self) -> Gains: ...
    @property
    def controller_name(self) -> str: ...
    @property
    def controller(self) -> Controller: ...
    @property
    def realism(self) -> Realism: ...
    @property
    def stop_event(self) -> SafetyStop | None: ...


@dataclass(frozen=True)
class Window:
    """The history rows of a step's window: columns by name, plus the run's ``Source``."""

    rows: np.ndarray
    session: Source

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[:, CSV_INDEX[name]]


@dataclass(frozen=True)
class MeasureSpec:
    """A measure: unit, kind (``number`` or ``bool``), what it is, and its function."""

    unit: str
    kind: str
    description: str
    fn: Callable[[Window], float | bool]
    needs_rows: bool = True


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


def _peak(name: str) -> Callable[[Window], float]:
    return lambda w: float(np.max(np.abs(w[name])))


def zero_crossing_hz(x: np.ndarray, t: np.ndarray) -> float:
    """Frequency of the oscillation in ``x`` from the zero crossings of its rate ẋ [Hz].

    The crossings of ẋ (central differences) are the extremes of x, interpolated linearly;
    f = (n − 1) / (2 (t_last − t_first)) over n crossings (two per period). A constant or
    slow offset in x, such as the slow mode under the vibration, barely moves them (its rate
    is small), where the crossings of x about its mean would shift with it.
    """
    d = np.gradient(x, t)
    i = np.nonzero(np.signbit(d[1:]) != np.signbit(d[:-1]))[0]
    if len(i) < MIN_CROSSINGS:
        raise MeasureError(f"too few oscillations in the window to read a frequency ({len(i)} extremes)")
    tc = t[i] - d[i] * (t[i + 1] - t[i]) / (d[i + 1] - d[i])
    return float((len(tc) - 1) / (2.0 * (tc[-1] - tc[0])))


def _clipped(w: Window) -> float:
    return float(np.mean(np.abs(w["tau_m_cmd"]) > w.session.joint.tau_max * (1.0 + SAT_TOL)))


def _saturated(w: Window) -> float:
    return float(np.mean(np.abs(w["tau_m"]) >= w.session.joint.tau_max * (1.0 - SAT_TOL)))


def _deflection_hz(w: Window) -> float:
    return zero_crossing_hz(w["theta"] - w["q"], w["t"])


def _stiffness(w: Window) -> float:
    j = w.session.joint
    return (2.0 * math.pi * _deflection_hz(w)) ** 2 / (1.0 / j.M + 1.0 / j.B)


def _link_stiffness(w: Window) -> float:
    """mean τ_ext / mean (q − q_d) [N·m/rad]: under a steady push or against a wall, at rest,
    the stiffness the environment feels."""
    ext, dq = float(np.mean(w["tau_ext"])), float(np.mean(w["q"] - w["q_d"]))
    if ext == 0.0 or dq == 0.0:
        raise MeasureError("nothing pushed on the link in the window: no stiffness to read")
    return ext / dq


def _step(w: Window) -> tuple[float, float]:
    """The step q moves through in the window: (final q_d, q_d,final − q at the window's start)."""
    final = float(w["q_d"][-1])
    size = final - float(w["q"][0])
    if size == 0.0:
        raise MeasureError("the link starts at the final reference: no step to measure in the window")
    return final, size


def _overshoot(w: Window) -> float:
    final, size = _step(w)
    return max(0.0, float(np.max(math.copysign(1.0, size) * (w["q"] - final)))) / abs(size) * 100.0


def _settling(w: Window) -> float:
    final, size = _step(w)
    out = np.flatnonzero(np.abs(w["q"] - final) > SETTLE_BAND * abs(size))
    t = w["t"]
    if len(out) == 0:
        return float(t[0])
    return math.inf if out[-1] == len(t) - 1 else float(t[out[-1] + 1])


def _separation(w: Window) -> Separation:
    from fjmpc_lab.analysis import eigen

    s = w.session
    fn = eigen.separation_of(s.controller_name)
    if fn is None:
        *most, last = eigen.with_separation()
        defined = f"{', '.join(most)} and {last}" if most else last
        raise MeasureError(f"the eigen separation is defined for {defined}, not {s.controller_name}")
    return fn(s.joint, s.gains)


def _spectral_radius(w: Window) -> float:
    from fjmpc_lab.analysis.eigen import discrete_closed_loop

    s = w.session
    return float(np.max(np.abs(np.linalg.eigvals(discrete_closed_loop(s.controller, s.realism.true_joint(s.joint))))))


MEASURES: dict[str, MeasureSpec] = {
    "pos_rmse": MeasureSpec("rad", "number", "√mean((q − q_d)²)", lambda w: _rms(w["q"] - w["q_d"])),
    "vel_rmse": MeasureSpec("rad/s", "number", "√mean((q̇ − q̇_d)²)", lambda w: _rms(w["dq"] - w["dq_d"])),
    "mean_abs_error": MeasureSpec(
        "rad", "number", "mean |q − q_d|", lambda w: float(np.mean(np.abs(w["q"] - w["q_d"])))
    ),
    "max_abs_q": MeasureSpec("rad", "number", "max |q|", _peak("q")),
    "max_abs_dq": MeasureSpec("rad/s", "number", "max |q̇|", _peak("dq")),
    "max_abs_deflection": MeasureSpec(
        "rad", "number", "max |θ − q|", lambda w: float(np.max(np.abs(w["theta"] - w["q"])))
    ),
    "max_abs_tau_m_cmd": MeasureSpec("N·m", "number", "max |τ_m,cmd|", _peak("tau_m_cmd")),
    "max_abs_tau_m_slow": MeasureSpec("N·m", "number", "max |τ_m,slow|", _peak("tau_m_slow")),
    "max_abs_tau_m_fast": MeasureSpec("N·m", "number", "max |τ_m,fast|", _peak("tau_m_fast")),
    "clipped_fraction": MeasureSpec("", "number", "share of steps with |τ_m,cmd| > τ_max", _clipped),
    "saturated_fraction": MeasureSpec("", "number", "share of steps with the applied |τ_m| at ±τ_max", _saturated),
    "overshoot_pct": MeasureSpec("%", "number", "overshoot of q past the final q_d", _overshoot),
    "settling_time": MeasureSpec("s", "number", "when q entered the final q_d's 2 % band for good", _settling),
    "deflection_hz": MeasureSpec("Hz", "number", "oscillation frequency of θ − q", _deflection_hz),
    "q_hz": MeasureSpec("Hz", "number", "oscillation frequency of q", lambda w: zero_crossing_hz(w["q"], w["t"])),
    "stiffness_from_hz": MeasureSpec("N·m/rad", "number", "K = (2πf)²/(1/M + 1/B) from θ − q's frequency", _stiffness),
    "link_stiffness": MeasureSpec(
        "N·m/rad", "number", "the stiffness the link shows, mean τ_ext / mean (q − q_d)", _link_stiffness
    ),
    "safety_stop": MeasureSpec(
        "", "bool", "the safety envelope stopped the run", lambda w: w.session.stop_event is not None
    ),
    "safety_stop_t": MeasureSpec(
        "s",
        "number",
        "time of the safety stop (inf: none)",
        lambda w: math.inf if w.session.stop_event is None else w.session.stop_event.t,
    ),
    "eigen_coupling": MeasureSpec(
        "",
        "number",
        "coupling of the closed loop vs the ideal time scales",
        lambda w: float(_separation(w).coupling),
        needs_rows=False,
    ),
    "eigen_separated": MeasureSpec(
        "",
        "bool",
        "the eigen verdict: time scales separated",
        lambda w: bool(_separation(w).separated),
        needs_rows=False,
    ),
    "spectral_radius": MeasureSpec(
        "", "number", "max |z| of the closed loop on the true plant", _spectral_radius, needs_rows=False
    ),
}


def measure_session(session: LabSession, quantity: str, t_from: float = 0.0, t_to: float | None = None) -> float | bool:
    """``quantity`` (a key of ``MEASURES``) of ``session`` now, over t_from ≤ t ≤ t_to [s].

    Raises:
        MeasureError: no history rows in the window (e.g. not run since setting up), or the
            quantity is not defined for this session (too few oscillations, no step, an
            eigen measure for a controller without one).
    """
    with session.lock:
        rows = session.history.last()
    return measure_rows(session, rows, quantity, t_from, t_to)


def measure_rows(
    source: Source, rows: np.ndarray, quantity: str, t_from: float = 0.0, t_to: float | None = None
) -> float | bool:
    """``quantity`` of a run's history ``rows`` (``CSV_COLUMNS``) and ``source``, over t_from ≤ t ≤ t_to [s].

    Raises:
        MeasureError: as ``measure_session``.
    """
    spec = MEASURES[quantity]
    if spec.needs_rows:
        t = rows[:, CSV_INDEX["t"]]
        hi = math.inf if t_to is None else t_to + 1e-9
        rows = rows[(t >= t_from - 1e-9) & (t <= hi)]
        if len(rows) == 0:
            end = f"{t_to:g}" if t_to is not None else "the end"
            raise MeasureError(f"no data from t = {t_from:g} s to {end}: set up and run the step first")
    return spec.fn(Window(rows, source))

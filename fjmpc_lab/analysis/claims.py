"""The paper's Sec. IV claims against the ideal twin, the hardware preset and the fitted one, as one table.

``claims()`` runs the five controllers (Table I presets) on the paper's experiments under each
realism preset and returns one ``ClaimRow`` per claim: the claim, what the paper reports, and
for each preset a verdict (yes / no / partly / not testable) with the figures behind it.
``stop_rows()`` gives SP's chirp RMSE under each safety-stop rule (``fjmpc_lab.engine.safety``).
``markdown()`` writes both as the README's tables; ``splice()`` puts them between the README's
markers, so the README's claims table is the generated one (``fjmpc-lab reproduce claims``).

Measures (all from the runs' own records):

- the chirp's and the septic's position RMSE [rad], with ``preview`` on and off;
- Fig. 6 (the 0.26 rad step): peak |τ_m,cmd| [N·m] and the steps at ±τ_max; the overshoot [%];
- Fig. 9 (the pendulum strike at 0.5 s): SP's saturation episodes (runs of consecutive steps at
  ±τ_max) and its peak |τ_m,cmd|; the damping as max |q| from 1 s after the strike [rad];
- the velocity / position RMSE ratio on the chirp [1/s], the paper's from its Table II;
- Sec. IV-C: the stiffness τ_push/Δq the link shows under a 10 N·m push when K_d = 150 N·m/rad
  is asked for (``fjmpc_lab.analysis.interaction``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fjmpc_lab.engine.safety import STOP_RULES

FIVE = ("motor-pd", "sp", "mpc-full", "mpc-slow", "mpc-fast")
REALISMS = ("ideal", "hardware", "fitted")
#: the paper's Table II: position [rad] and velocity [rad/s] RMSE on the chirp
PAPER = {
    "motor-pd": (0.1945, 2.1071),
    "sp": (0.0893, 1.4248),
    "mpc-full": (0.1364, 1.5461),
    "mpc-slow": (0.1509, 1.7658),
    "mpc-fast": (0.0803, 0.7692),
}
BEGIN, END = "<!-- claims:begin (fjmpc-lab reproduce claims) -->", "<!-- claims:end -->"
T_STRIKE = 0.5  #: the pendulum's strike [s] (``PendulumImpact().t_impact``)


@dataclass(frozen=True)
class ClaimRow:
    """One claim: where, what, the paper's figure, and per realism preset the verdict text."""

    where: str
    claim: str
    paper: str
    found: tuple[str, ...]  #: one text per ``REALISMS`` entry


def run_scenario(controller: str, reference: str, realism: str, **settings: Any) -> Any:
    """One run of the scenario of these registry settings (``Scenario.from_settings``)."""
    from fjmpc_lab.engine.scenario import Scenario
    from fjmpc_lab.runs.simulate import simulate

    sc = Scenario.from_settings({"controller": controller, "reference": reference, "realism": realism, **settings})
    return simulate(
        sc.make_controller(),
        sc.make_reference(),
        safety=sc.safety,
        realism=sc.realism,
        disturbance=sc.disturbance,
        duration=sc.duration,
    )


def _g(x: float) -> str:
    return f"{x:.2g}" if abs(x) < 0.01 else f"{x:.3g}"


def _episodes(at_limit: np.ndarray) -> int:
    """Runs of consecutive True."""
    a = np.asarray(at_limit, dtype=bool)
    return int(np.count_nonzero(a[1:] & ~a[:-1]) + bool(a[:1].any()))


class _Runs:
    """The runs of one realism preset, each computed once."""

    def __init__(self, realism: str, progress: Callable[[], None]) -> None:
        self.realism, self.progress = realism, progress
        self._cache: dict[tuple[Any, ...], Any] = {}

    def get(self, controller: str, reference: str, **settings: Any) -> Any:
        key = (controller, reference, tuple(sorted(settings.items())))
        if key not in self._cache:
            self._cache[key] = run_scenario(controller, reference, self.realism, **settings)
            self.progress()
        return self._cache[key]

    def rmse(self, reference: str, **settings: Any) -> dict[str, float]:
        return {c: self.get(c, reference, **settings).metrics["pos_rmse"] for c in FIVE}


def _lowest(r: dict[str, float]) -> str:
    return min(r, key=lambda c: r[c])


def _chirp_lowest(runs: _Runs) -> str:
    r, held = runs.rmse("chirp"), runs.rmse("chirp", preview=False)
    v = "yes" if _lowest(r) == "mpc-fast" else "no"
    w = "yes" if _lowest(held) == "mpc-fast" else "no"
    lo, hl = _lowest(r), _lowest(held)
    return f"**{v}**: lowest {lo} {_g(r[lo])}, MPC-fast {_g(r['mpc-fast'])}; held reference: {w} ({hl} {_g(held[hl])})"


def _septic_lowest(runs: _Runs) -> str:
    r, held = runs.rmse("septic"), runs.rmse("septic", preview=False)
    v = "yes" if _lowest(r) == "mpc-fast" else "no"
    w = "yes" if _lowest(held) == "mpc-fast" else "no"
    first, hl = sorted(r, key=lambda c: r[c])[:3], _lowest(held)
    return f"**{v}**: " + " < ".join(f"{c} {_g(r[c])}" for c in first) + f"; held reference: {w} ({hl} {_g(held[hl])})"


def _step_torque(runs: _Runs) -> str:
    at = {}
    for c in FIVE:
        tr = runs.get(c, "step")
        at[c] = int(np.count_nonzero(np.abs(tr.tau_m) >= 100.0 * (1 - 1e-9)))
    peak = {c: runs.get(c, "step").metrics["max_abs_tau_m_cmd"] for c in FIVE}
    v = "no" if at["mpc-full"] or at["mpc-fast"] else "yes"
    return (
        f"**{v}**: MPC-full and MPC-fast at ±100 N·m for {at['mpc-full']} and {at['mpc-fast']} steps, "
        f"motor-PD peaks at {peak['motor-pd']:.0f} N·m"
    )


def _slow_converges_slower(runs: _Runs) -> str:
    slow, fast = runs.get("mpc-slow", "step").metrics, runs.get("mpc-fast", "step").metrics
    v = "no" if slow["overshoot_pct"] > 10.0 else "yes"

    def settles(m: dict[str, float]) -> str:
        t = m["settling_time_s"]
        return "does not settle in 3 s" if np.isnan(t) else f"settles in {t:.2f} s"

    return (
        f"**{v}**: MPC-slow overshoots {slow['overshoot_pct']:.0f} % ({settles(slow)}; "
        f"MPC-fast {fast['overshoot_pct']:.0f} %, {settles(fast)})"
    )


def _sp_saturates(runs: _Runs) -> str:
    tr = runs.get("sp", "hold", disturbance="impact")
    n = _episodes(np.abs(tr.tau_m) >= 100.0 * (1 - 1e-9))
    v = "yes" if n == 2 else "no"
    return f"**{v}**: {n} saturation episodes, peak {tr.metrics['max_abs_tau_m_cmd']:.0f} N·m"


def _damps_best(runs: _Runs) -> str:
    rest = {}
    for c in FIVE:
        tr = runs.get(c, "hold", disturbance="impact")
        rest[c] = float(np.max(np.abs(tr.q[tr.t >= T_STRIKE + 1.0])))
    order = sorted(rest, key=lambda c: rest[c])
    v = "yes" if order[0] == "mpc-fast" else "no"
    return f"**{v}**: max \\|q\\| from 1 s after the strike: " + " < ".join(f"{c} {rest[c]:.1g}" for c in order[:3])


def _same_impact(runs: _Runs) -> str:
    peaks = [float(np.max(np.abs(runs.get(c, "hold", disturbance="impact").dq))) for c in FIVE]
    v = "yes" if max(peaks) - min(peaks) < 0.02 * max(peaks) else "partly"
    return f"**{v}**: peak \\|q̇\\| {min(peaks):.3f}–{max(peaks):.3f} rad/s"


def _sp_saturates_chirp(runs: _Runs) -> str:
    sp = runs.get("sp", "chirp").metrics
    mpc = max(runs.get(c, "chirp").metrics["max_abs_tau_m_cmd"] for c in ("mpc-full", "mpc-slow", "mpc-fast"))
    v = "yes" if sp["max_abs_tau_m_cmd"] > 100.0 and mpc <= 100.0 + 1e-9 else "no"
    return f"**{v}**: SP asks up to {sp['max_abs_tau_m_cmd']:.0f} N·m; the MPCs at most {mpc:.0f} N·m"


def _only_sp_stops(runs: _Runs) -> str:
    stopped = [c for c in FIVE if runs.get(c, "chirp").stop is not None]
    v = "yes" if stopped == ["sp"] else "no"
    t = runs.get("sp", "chirp").stop
    return f"**{v}**: stopped: {', '.join(stopped) or 'none'}" + (f" (SP at {t.t:.2f} s)" if t else "")


def _fast_rmse(runs: _Runs) -> str:
    x = runs.rmse("chirp")["mpc-fast"]
    return f"**no**: {x:.3f} rad" if abs(x - 0.0803) > 0.2 * 0.0803 else f"**yes**: {x:.3f} rad"


def _ratio(runs: _Runs) -> str:
    r = [runs.get(c, "chirp").metrics["vel_rmse"] / runs.get(c, "chirp").metrics["pos_rmse"] for c in FIVE]
    paper = [v / p for p, v in PAPER.values()]
    v = "yes" if min(r) >= 0.8 * min(paper) and max(r) <= 1.25 * max(paper) else "no"
    return f"**{v}**: {min(r):.1f}–{max(r):.1f} s⁻¹"


def _stiffness(runs: _Runs) -> str:
    from fjmpc_lab.analysis import interaction as ia

    K_d = ia.K_D_FIG
    k = {c.label: ia.push_stiffness(c, runs.realism, K_d) for c in ia.CASES if c.controller in ("sp", "mpc-fast")}
    runs.progress()
    printed, observed, sp = k[ia.CASES[2].label], k[ia.CASES[3].label], k[ia.CASES[1].label]

    def err(x: float) -> str:
        return f"{100.0 * (x - K_d) / K_d:+.0f} %"

    v = "no" if abs(printed - K_d) > 0.02 * K_d else "yes"
    return (
        f"**{v}** as printed: K_d {K_d:g} N·m/rad asked, MPC-fast {printed:.0f} ({err(printed)}); "
        f"with a τ_ext observer in (14) {observed:.0f} ({err(observed)}); SP {sp:.0f} ({err(sp)})"
    )


#: (where, claim, paper's figure, measure of one realism's runs)
CLAIMS: tuple[tuple[str, str, str, Callable[[_Runs], str] | None], ...] = (
    ("Table II", "MPC-fast has the lowest chirp error", "MPC-fast 0.080 rad, lowest", _chirp_lowest),
    ("Table II", "only SP's run is stopped", "SP: safety stop", _only_sp_stops),
    ("Table II", "chirp RMSE of MPC-fast", "0.080 rad", _fast_rmse),
    ("Table II", "velocity / position RMSE ratio", "9.6–16 s⁻¹", _ratio),
    ("Fig. 6", "the MPCs minimise the motor torque on the step", "MPC-fast smooth, fast", _step_torque),
    ("Fig. 6", "MPC-slow converges slower", "slower convergence", _slow_converges_slower),
    ("Fig. 7", "MPC-fast has the lowest septic error", "lowest error", _septic_lowest),
    ("Fig. 8", "SP's command saturates, no MPC exceeds the limits", "SP saturated; MPCs within", _sp_saturates_chirp),
    ("Fig. 9", "the same impact for every controller", "comparable peak velocity", _same_impact),
    ("Fig. 9", "SP saturates twice on the impact", "twice", _sp_saturates),
    ("Fig. 9", "MPC-fast damps best", "superior damping", _damps_best),
    (
        "Sec. IV-C",
        "MPC-fast under a link-side impedance loop: the perceived stiffness can be specified accurately",
        "stated, not measured",
        _stiffness,
    ),
)


def claims(realisms: Iterable[str] = REALISMS, progress: Callable[[float], None] | None = None) -> list[ClaimRow]:
    """Every claim of ``CLAIMS`` measured under each realism preset (the runs computed once each)."""
    realisms = tuple(realisms)
    total = len(realisms) * 32  # about the runs the claims need, for the progress bar
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(min(done[0] / total, 0.99))

    runs = [_Runs(r, tick) for r in realisms]
    rows = []
    for where, claim, paper, measure in CLAIMS:
        found = tuple("not testable" if measure is None else measure(r) for r in runs)
        rows.append(ClaimRow(where, claim, paper, found))
    return rows


def stop_rows(realisms: Iterable[str] = REALISMS) -> list[tuple[str, tuple[str, ...]]]:
    """SP's chirp RMSE [rad] (and its stop) under each rule of ``STOP_RULES``, per realism preset."""
    out = []
    for rule in STOP_RULES:
        cells = []
        for r in realisms:
            tr = run_scenario("sp", "chirp", r, stop=rule)
            stop = f"stop at {tr.stop.t:.2f} s" if tr.stop else "no stop"
            cells.append(f"{tr.metrics['pos_rmse']:.4f} ({stop})")
        out.append((rule, tuple(cells)))
    return out


def markdown(rows: list[ClaimRow], stops: list[tuple[str, tuple[str, ...]]], realisms: Iterable[str] = REALISMS) -> str:
    """The claims table and the stop table as Markdown, between the README's markers."""
    realisms = tuple(realisms)
    head = "| where | claim | paper | " + " | ".join(realisms) + " |"
    lines = [BEGIN, "", head, "|" + "---|" * (3 + len(realisms))]
    lines += [f"| {r.where} | {r.claim} | {r.paper} | " + " | ".join(r.found) + " |" for r in rows]
    lines += ["", "SP's chirp RMSE [rad] under each safety-stop rule (`stop`; the paper: 0.0893, stopped):", ""]
    lines += ["| `stop` | " + " | ".join(realisms) + " |", "|" + "---|" * (1 + len(realisms))]
    lines += [f"| `{rule}` | " + " | ".join(cells) + " |" for rule, cells in stops]
    return "\n".join([*lines, "", END])


def splice(text: str, block: str) -> str:
    """``text`` with the part from ``BEGIN`` to ``END`` replaced by ``block`` (ValueError if absent)."""
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise ValueError(f"no {BEGIN} … {END} block")
    return text[:i] + block + text[j + len(END) :]


__all__ = ["CLAIMS", "ClaimRow", "claims", "markdown", "run_scenario", "splice", "stop_rows"]

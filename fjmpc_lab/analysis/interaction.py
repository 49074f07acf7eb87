"""Sec. IV-C: the stiffness the link shows its environment, against the stiffness asked for.

The link-side law (10) is an impedance: K_q = (M + B_d)·ω_n² and D_q its stiffness and
damping (the paper: "the desired link-side stiffness and damping"). Asking for K_d sets
ω_n = √(K_d/J), J the law's ``impedance_inertia`` (M + B_d for SP and MPC-fast; M + B for
motor-PD, whose K_p then sits in series with the joint's spring), and ζ = ``ZETA_D``.
MPC-slow and MPC-full have no such stiffness to ask for (their MPC is the outer loop):
they run at their Table I gains, for comparison.

Two experiments on the paper's joint, both from rest at q_d = 0:

- **push**: a known τ_ext = ``TAU_PUSH`` on the link from 0.5 s (``Push``). The perceived
  stiffness is τ_push/Δq, Δq the mean of q over the last 0.5 s of 3 s less its mean before
  the push.
- **wall**: the septic reference to 0.26 rad through a wall at ``Q_WALL`` (``Wall``, a soft
  and a stiff one, ``K_WALLS``, d_wall = 10 N·m·s/rad), for 5 s. The steady contact torque
  against the K_d·k_wall/(K_d + k_wall)·(q_d − q_wall) of a link of stiffness K_d, its peak,
  how long the contact rings (until the torque stays within 10 % of its steady value), and
  whether the link has come to rest at all (else it bounces in a limit cycle).

MPC-fast runs twice: with eq. (14) as printed (``K_O = 0``: τ_ext left out of the quasi-steady
torque) and with the external-torque observer (``K_O = 50`` 1/s, ``MPCFastObserved``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

K_DS = (50.0, 150.0, 300.0)  #: the stiffnesses asked for [N·m/rad]
K_D_FIG = 150.0  #: the one of the figure and the wall [N·m/rad]
ZETA_D = 1.0  #: damping ratio of the asked impedance
TAU_PUSH = 10.0  #: the push [N·m]
PUSH_LEVELS = (2.5, 5.0, 7.5, 10.0)  #: the figure's pushes [N·m]
T_PUSH, T_END = 0.5, 3.0  #: push from, run length [s]
Q_WALL, D_WALL = 0.2, 10.0  #: the wall [rad, N·m·s/rad]
K_WALLS = (1e3, 1e4)  #: a soft and a stiff wall [N·m/rad]
T_WALL = 5.0  #: the wall runs' length [s]
BOUNCING = 0.01  #: |q̇| over the last 0.5 s above this [rad/s]: the contact has not come to rest
K_O = 50.0  #: MPC-fast's observer gain in its observed case [1/s]
REALISMS = ("ideal", "hardware")


@dataclass(frozen=True)
class Case:
    """A controller as the interaction runs it: its label, name and extra settings."""

    label: str
    controller: str
    settings: tuple[tuple[str, Any], ...] = ()


CASES = (
    Case("motor-PD", "motor-pd"),
    Case("SP", "sp"),
    Case("MPC-fast, (14) as printed", "mpc-fast", (("K_O", 0.0),)),
    Case("MPC-fast, τ_ext observer", "mpc-fast", (("K_O", K_O),)),
    Case("MPC-slow (Table I)", "mpc-slow"),
    Case("MPC-full (Table I)", "mpc-full"),
)


def asked_settings(case: Case, K_d: float) -> dict[str, Any] | None:
    """The settings that ask ``case`` for the link stiffness K_d [N·m/rad], or None if it has none."""
    from fjmpc_lab.engine.controllers import PRESETS
    from fjmpc_lab.engine.controllers.registry import controller_class
    from fjmpc_lab.engine.params import JointParams

    gains = dataclasses.replace(PRESETS[case.controller], **dict(case.settings))
    J = controller_class(case.controller).impedance_inertia(JointParams(), gains)
    if J is None:
        return None
    return {"omega_n": float(np.sqrt(K_d / J)), "zeta": ZETA_D}


def _run(case: Case, realism: str, K_d: float | None, reference: str, **settings: Any) -> Any:
    """``case`` asked for K_d [N·m/rad] (None: at its Table I gains) under ``realism``."""
    from fjmpc_lab.analysis.claims import run_scenario

    asked = (asked_settings(case, K_d) if K_d is not None else None) or {}
    return run_scenario(case.controller, reference, realism, **dict(case.settings), **asked, **settings)


def push_stiffness(case: Case, realism: str, K_d: float, tau: float = TAU_PUSH) -> float:
    """The perceived stiffness τ/Δq [N·m/rad] under a push of τ [N·m] (NaN if the run stopped)."""
    tr = _run(case, realism, K_d, reference="hold", disturbance="push", tau_push=tau, t_push=T_PUSH, duration=T_END)
    if tr.stop is not None:
        return float("nan")
    before = float(np.mean(tr.q[(tr.t >= T_PUSH - 0.2) & (tr.t < T_PUSH)]))
    after = float(np.mean(tr.q[tr.t >= T_END - 0.5]))
    return tau / (after - before)


@dataclass(frozen=True)
class WallResult:
    """One run against the wall: times [s], contact torque on the link [N·m], and its summary."""

    t: np.ndarray
    tau_ext: np.ndarray
    peak: float  #: max |τ_ext| [N·m]
    steady: float  #: mean |τ_ext| over the last 0.5 s [N·m]
    expected: float  #: K_d·k_wall/(K_d + k_wall)·(q_d − q_wall) [N·m] (NaN: no K_d asked)
    stopped: bool
    settle_s: float  #: from the first touch until |τ_ext| stays within 10 % of ``steady`` [s]
    bouncing: bool  #: still moving at the end (|q̇| > ``BOUNCING``): a limit cycle against the wall

    @property
    def overshoot_pct(self) -> float:
        """(peak − steady)/steady [%]."""
        return 100.0 * (self.peak - self.steady) / self.steady if self.steady > 0 else float("nan")


def table_i_stiffness(case: Case) -> float | None:
    """The link stiffness ``case`` asks for at its Table I gains, J·ω_n² [N·m/rad] (None: none)."""
    from fjmpc_lab.engine.controllers import PRESETS
    from fjmpc_lab.engine.controllers.registry import controller_class
    from fjmpc_lab.engine.params import JointParams

    gains = dataclasses.replace(PRESETS[case.controller], **dict(case.settings))
    J = controller_class(case.controller).impedance_inertia(JointParams(), gains)
    return None if J is None else J * gains.omega_n**2


def wall_run(case: Case, realism: str, k_wall: float, K_d: float | None = K_D_FIG) -> WallResult:
    """``case`` on the septic to 0.26 rad through a wall of stiffness k_wall [N·m/rad] at
    ``Q_WALL``, asked for K_d [N·m/rad] (None: at its Table I gains)."""
    tr = _run(
        case,
        realism,
        K_d,
        reference="septic",
        disturbance="wall",
        q_wall=Q_WALL,
        k_wall=k_wall,
        d_wall=D_WALL,
        duration=T_WALL,
    )
    ext = np.abs(tr.tau_ext)
    q_d = float(tr.q_d[-1])
    K = table_i_stiffness(case) if K_d is None else K_d if asked_settings(case, K_d) is not None else None
    expected = K * k_wall / (K + k_wall) * (q_d - Q_WALL) if K is not None else float("nan")
    last = tr.t >= T_WALL - 0.5
    steady = float(np.mean(ext[last]))
    bouncing = bool(np.max(np.abs(tr.dq[last])) > BOUNCING)
    touch = np.flatnonzero(ext > 0.0)
    off = np.flatnonzero(np.abs(ext - steady) > 0.1 * steady)
    settle = float(tr.t[off[-1]] - tr.t[touch[0]]) if touch.size and off.size else float("nan")
    return WallResult(tr.t, tr.tau_ext, float(ext.max()), steady, expected, tr.stop is not None, settle, bouncing)


@dataclass(frozen=True)
class Row:
    """One case's row of the interaction table (per realism: perceived stiffness per K_d, wall)."""

    case: Case
    asked: bool
    push: dict[str, tuple[float, ...]]  #: realism → perceived stiffness per ``K_DS`` [N·m/rad]
    #: (realism, k_wall, K_d) → the wall run asked for K_d (None: at Table I gains)
    wall: dict[tuple[str, float, float | None], WallResult]


def interaction(realisms: tuple[str, ...] = REALISMS, progress: Callable[[float], None] | None = None) -> list[Row]:
    """Every case's push stiffnesses and wall run under each realism preset."""
    total, done = len(CASES) * len(realisms) * (len(K_DS) + 2 * len(K_WALLS)), 0
    rows = []
    for case in CASES:
        asked = asked_settings(case, K_DS[0]) is not None
        push: dict[str, tuple[float, ...]] = {}
        wall: dict[tuple[str, float, float | None], WallResult] = {}
        for r in realisms:
            ks = []
            for K_d in K_DS if asked else K_DS[:1]:  # without a K_d to ask, one run
                ks.append(push_stiffness(case, r, K_d))
                done += 1 if asked else len(K_DS)
                if progress:
                    progress(min(done / total, 0.99))
            push[r] = tuple(ks)
            for k_wall in K_WALLS:
                for K_w in (K_D_FIG, None) if asked else (None,):
                    wall[r, k_wall, K_w] = wall_run(case, r, k_wall, K_w)
                done += 2
            if progress:
                progress(min(done / total, 0.99))
        rows.append(Row(case, asked, push, wall))
    return rows


def _pct(x: float, ref: float) -> str:
    return f"{100.0 * (x - ref) / ref:+.1f} %"


def markdown(rows: list[Row], realisms: tuple[str, ...] = REALISMS) -> str:
    """The two tables: perceived stiffness per K_d asked, and the wall."""
    head = " | ".join(f"K_d = {k:g}" for k in K_DS)
    out = [
        f"Perceived stiffness τ_push/Δq [N·m/rad] under a {TAU_PUSH:g} N·m push, against the K_d asked for "
        f"(ζ = {ZETA_D:g}):",
        "",
        "| controller | realism | " + head + " |",
        "|---|---|" + "---|" * len(K_DS),
    ]
    for row in rows:
        for r in realisms:
            ks = row.push[r]
            if row.asked:
                cells = [f"{k:.1f} ({_pct(k, kd)})" for k, kd in zip(ks, K_DS, strict=True)]
            else:
                cells = [f"{ks[0]:.1f} at its Table I gains", *["–"] * (len(K_DS) - 1)]
            out.append(f"| {row.case.label} | {r} | " + " | ".join(cells) + " |")
    out += [
        "",
        f"Against a wall at {Q_WALL:g} rad (d_wall = {D_WALL:g} N·m·s/rad) on the septic to 0.26 rad, asked for "
        f"K_d = {K_D_FIG:g} N·m/rad or at Table I's gains; the contact torque over the last 0.5 s of {T_WALL:g} s:",
        "",
        "| controller | gains | realism | k_wall [N·m/rad] | steady [N·m] | a link of that stiffness [N·m] "
        "| peak [N·m] | within 10 % after [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        for K_d in (K_D_FIG, None) if row.asked else (None,):
            K1 = table_i_stiffness(row.case)
            gains = f"K_d {K_d:g}" if K_d is not None else "Table I" + (f" (K {K1:.0f})" if K1 else "")
            for r in realisms:
                for k_wall in K_WALLS:
                    w = row.wall[r, k_wall, K_d]
                    exp = "–" if np.isnan(w.expected) else f"{w.expected:.2f}"
                    if w.stopped:
                        steady, settle = "safety stop", "–"
                    elif w.bouncing:
                        steady, settle = f"**bounces** (mean {w.steady:.1f})", "never"
                    else:
                        steady, settle = f"{w.steady:.2f}", f"{w.settle_s:.2f}"
                    out.append(
                        f"| {row.case.label} | {gains} | {r} | {k_wall:g} | {steady} | {exp} | {w.peak:.1f} "
                        f"| {settle} |"
                    )
    return "\n".join(out)


def csv_rows(rows: list[Row], realisms: tuple[str, ...] = REALISMS) -> list[dict[str, Any]]:
    """One CSV row per case, realism and experiment (a push at one K_d, or a wall)."""
    out: list[dict[str, Any]] = []
    for row in rows:
        for r in realisms:
            for i, K_d in enumerate(K_DS if row.asked else (float("nan"),)):
                out.append(
                    {
                        "controller": row.case.label,
                        "realism": r,
                        "experiment": "push",
                        "K_d_asked": K_d,
                        "k_wall": "",
                        "K_perceived": row.push[r][i],
                        "steady_Nm": "",
                        "expected_Nm": "",
                        "peak_Nm": "",
                        "settle_s": "",
                        "bouncing": "",
                    }
                )
            for (rw, k_wall, K_w), w in row.wall.items():
                if rw != r:
                    continue
                out.append(
                    {
                        "controller": row.case.label,
                        "realism": r,
                        "experiment": "wall",
                        "K_d_asked": float("nan") if K_w is None else K_w,
                        "k_wall": k_wall,
                        "K_perceived": "",
                        "steady_Nm": w.steady,
                        "expected_Nm": w.expected,
                        "peak_Nm": w.peak,
                        "settle_s": w.settle_s,
                        "bouncing": w.bouncing,
                    }
                )
    return out


def figure(rows: list[Row], path: Path) -> Path:
    """τ_push against Δq on the ideal twin with the line of K_d, and the wall's contact torque."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fjmpc_lab.engine.controllers.registry import color

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for row in rows:
        if not row.asked:
            continue
        dq = [lvl / push_stiffness(row.case, "ideal", K_D_FIG, lvl) for lvl in PUSH_LEVELS]
        style = "--" if dict(row.case.settings).get("K_O") == 0.0 else "-"
        marker, size = ("s", 9) if row.case.controller == "sp" else ("o", 5)
        a.plot(dq, PUSH_LEVELS, style, marker=marker, ms=size, color=color(row.case.controller), label=row.case.label)
    x = np.linspace(0.0, max(PUSH_LEVELS) / K_D_FIG * 2.6, 2)
    a.plot(x, K_D_FIG * x, color="black", lw=0.8, label=f"K_d = {K_D_FIG:g} N·m/rad")
    a.set(xlabel="link deflection Δq [rad]", ylabel="τ_ext [N·m]", title="(a) the stiffness the link shows")
    a.legend(fontsize=8)
    for row in rows:
        w = row.wall["ideal", K_WALLS[-1], None]
        style = "--" if dict(row.case.settings).get("K_O") == 0.0 else "-"
        b.plot(w.t, -w.tau_ext, style, color=color(row.case.controller), label=row.case.label, lw=1)
    b.set(
        xlabel="t [s]",
        ylabel="wall torque on the link −τ_ext [N·m]",
        title=f"(b) against a wall of {K_WALLS[-1]:g} N·m/rad, Table I gains (ideal)",
    )
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


__all__ = [
    "CASES",
    "K_DS",
    "Case",
    "Row",
    "WallResult",
    "asked_settings",
    "csv_rows",
    "figure",
    "interaction",
    "markdown",
    "push_stiffness",
    "wall_run",
]

"""Matplotlib drawings of the reproduced results (Agg backend, no display needed).

Each ``plot_*`` takes computed results and returns a Figure; ``reproduce`` saves them.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from fjmpc_lab.analysis.feasibility import FeasibilityMap, border_line, outside_veil  # noqa: E402
from fjmpc_lab.analysis.validity import ValidityMap  # noqa: E402
from fjmpc_lab.engine.controllers import CONTROLLERS, MPCFast, make_controller  # noqa: E402
from fjmpc_lab.engine.controllers.registry import color  # noqa: E402
from fjmpc_lab.runs.trajectory import Trajectory  # noqa: E402

W_COLORS = ("tab:green", "tab:blue", "tab:red", "tab:purple", "tab:brown")


def _limits(ax: plt.Axes, tau_max: float) -> None:
    for s in (-1, 1):
        ax.axhline(s * tau_max, color="k", lw=0.8, ls=":")


def plot_table2(rows: list[dict]) -> Figure:
    """Bars of position and velocity RMSE: ours (chirp, simulated) beside the paper's hardware."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    names = [r["controller"] for r in rows]
    x = np.arange(len(names))
    for ax, key, unit in ((axes[0], "pos", "rad"), (axes[1], "vel", "rad/s")):
        ours = [r[f"{key}_rmse"] for r in rows]
        paper = [r[f"paper_{key}_rmse"] for r in rows]
        ax.bar(x - 0.2, ours, 0.4, label="simulation (ours)", color=[color(n) for n in names])
        ax.bar(x + 0.2, paper, 0.4, label="paper (hardware)", color="none", edgecolor="k", hatch="//")
        for i, r in enumerate(rows):
            if r["stop"] != "-":
                ax.annotate("stop", (x[i] - 0.2, ours[i]), ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, names)
        ax.set_ylabel(f"{key}. RMSE [{unit}]")
        ax.legend(fontsize=8)
    fig.suptitle("Table II: chirp 0 → 4 Hz, 20 s")
    return fig


TEXT = 9  #: [pt] numbers in the cells and legends (at the 110 dpi of ``reproduce``: ≈14 px; 6 pt was ≈9 px)


def plot_fig4(fm: FeasibilityMap) -> Figure:
    """Per structure: the p99 QP time of the default solver with its feasible border (every
    cell inside feasible, ``FeasibilityMap.border``); below, each solver's border as numbers
    (the largest N_C feasible up to, per N_P: one table instead of one line per solver on the
    map); then, where a solver counts them (qpOASES), its most working-set iterations per QP:
    a measure of the model-size effect that the load of a shared machine does not move."""
    n = len(fm.structures)
    counted = [
        v
        for v in range(len(fm.solvers))
        if fm.iterations_max is not None and np.any(np.isfinite(fm.iterations_max[:, v]))
    ]
    rows = 3 if counted else 2
    fig, axes = plt.subplots(rows, n, figsize=(5.4 * n, 4.6 * rows), constrained_layout=True, squeeze=False)
    ok = fm.feasible()
    d = fm.solvers.index("daqp") if "daqp" in fm.solvers else 0
    xs, ys = np.arange(len(fm.N_C)), np.arange(len(fm.N_P))
    limit = f"p99 ≤ {fm.margin * fm.Ts * 1e3:g} ms of the {fm.Ts * 1e3:g} ms period"
    for s, ax in enumerate(axes[0]):
        img = np.log10(fm.p99[s, d] * 1e6)
        im = ax.imshow(img, origin="lower", cmap="viridis", aspect="auto", vmin=0.5, vmax=4.0)
        for a in ys:
            for b in xs:
                v = fm.p99[s, d, a, b]
                if np.isfinite(v):
                    # dark text on the light (slow) end of viridis, white on the dark end
                    c = "k" if np.log10(v * 1e6) > 2.6 else "w"
                    ax.text(b, a, f"{v * 1e6:.0f}", ha="center", va="center", fontsize=TEXT, color=c)
                    if not ok[s, d, a, b]:
                        ax.text(b + 0.42, a + 0.42, "×", ha="right", va="top", fontsize=TEXT - 1, color="r")
        top = fm.border(s, d)
        ax.imshow(outside_veil(top, img.shape), origin="lower", aspect="auto")  # outside: faded
        x, y = border_line(top)
        ax.plot(x, y, color="r", lw=2.2, label=f"{fm.solvers[d]}: every cell inside feasible")
        if 50 in fm.N_P and 5 in fm.N_C:
            ax.plot(
                fm.N_C.index(5), fm.N_P.index(50), "s", mfc="none", color="m", ms=22, mew=2, label="paper N_P=50, N_C=5"
            )
        ax.set_xticks(xs, fm.N_C)
        ax.set_yticks(ys, fm.N_P)
        ax.set_xlabel("N_C")
        ax.set_ylabel("N_P")
        ax.set_title(f"{fm.structures[s]}: p99 QP [µs], {fm.solvers[d]}")
    axes[0][-1].legend(fontsize=TEXT, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.colorbar(im, ax=axes[0].tolist(), label="log10 p99 [µs]", shrink=0.8, location="bottom")
    # each solver's border as a number per N_P: the largest N_C up to which it is feasible
    sv = np.arange(len(fm.solvers))
    order = np.array(fm.N_C)
    for s, ax in enumerate(axes[1]):
        tops = np.array([fm.border(s, int(v)) for v in sv]).T  # (N_P, solvers): N_C index, −1 = none
        reach = np.where(tops >= 0, np.log10(order[np.maximum(tops, 0)]), np.nan)
        ax.imshow(reach, origin="lower", cmap="Greens", aspect="auto", vmin=-0.5, vmax=np.log10(max(fm.N_C)))
        for a in ys:
            for v in sv:
                t = tops[a, v]
                ax.text(v, a, str(fm.N_C[t]) if t >= 0 else "–", ha="center", va="center", fontsize=TEXT)
        ax.set_xticks(sv, [x.replace("qpsolvers:", "qps:\n") for x in fm.solvers], fontsize=TEXT - 1)
        ax.set_yticks(ys, fm.N_P)
        ax.set_ylabel("N_P")
        ax.set_title(f"{fm.structures[s]}: largest N_C with every N_C up to it feasible")
    if counted:
        v = counted[0]
        assert fm.iterations_max is not None
        its = fm.iterations_max[:, v]
        most = float(np.fmax(1.0, np.nanmax(its)))
        for s, ax in enumerate(axes[2]):
            im2 = ax.imshow(its[s], origin="lower", cmap="magma", aspect="auto", vmin=0.0, vmax=most)
            for a in ys:
                for b in xs:
                    if np.isfinite(its[s, a, b]):
                        c = "k" if its[s, a, b] > 0.6 * most else "w"
                        ax.text(b, a, f"{its[s, a, b]:.0f}", ha="center", va="center", fontsize=TEXT, color=c)
            ax.set_xticks(xs, fm.N_C)
            ax.set_yticks(ys, fm.N_P)
            ax.set_xlabel("N_C")
            ax.set_ylabel("N_P")
            ax.set_title(f"{fm.structures[s]}: most iterations per QP, {fm.solvers[v]}")
        fig.colorbar(
            im2, ax=axes[2].tolist(), label="working-set iterations (max per cell)", shrink=0.8, location="bottom"
        )
    fig.suptitle(f"Fig. 4: real-time feasibility ({limit}; red ×: over it)")
    return fig


def plot_fig5(vm: ValidityMap, mark: tuple[float, float] | None = (362.0, 2.0)) -> Figure:
    """Validity boundary per ω_n on one map, with eigen overlays; then the error per ω_n."""
    nw = len(vm.omega_n)
    fig, axes = plt.subplots(1, nw + 1, figsize=(4.2 * (nw + 1), 4.0), constrained_layout=True)
    KK, GG = np.meshgrid(vm.K, vm.gamma_rf)
    ax = axes[0]
    for w in range(nw):
        c = W_COLORS[w % len(W_COLORS)]
        err = np.minimum(vm.mean_abs_error[w], 10.0)
        ax.contour(KK, GG, err, levels=[vm.threshold], colors=[c], linewidths=2.0)
        ax.contour(KK, GG, vm.stable[w].astype(float), levels=[0.5], colors=[c], linestyles="--", linewidths=1.0)
        ax.contour(KK, GG, vm.separated[w].astype(float), levels=[0.5], colors=[c], linestyles=":", linewidths=1.0)
        ax.plot([], [], color=c, lw=2, label=f"ω_n = {vm.omega_n[w]:g} rad/s")
    ax.plot([], [], "k-", lw=2, label=f"mean |e| = {vm.threshold:g} rad (sim.)")
    ax.plot([], [], "k--", lw=1, label="linear stability")
    ax.plot([], [], "k:", lw=1, label="eigen separation")
    ax.set_title("SP invalid to the left of each line")
    for a in axes:
        a.set_xscale("log")
        a.set_xlabel("K [N·m/rad]")
        a.set_ylabel("γ_rf = B·B_d⁻¹")
        if mark is not None:
            a.plot(*mark, "k*", ms=10)
    ax.legend(fontsize=7, loc="upper right")
    for w in range(nw):
        a = axes[w + 1]
        err = np.log10(np.clip(vm.mean_abs_error[w], 1e-3, 1e2))
        im = a.pcolormesh(KK, GG, err, cmap="magma_r", vmin=-3, vmax=1, shading="auto")
        a.contour(KK, GG, np.minimum(vm.mean_abs_error[w], 10.0), levels=[vm.threshold], colors="c", linewidths=1.5)
        a.set_title(f"ω_n = {vm.omega_n[w]:g} rad/s: log10 mean |e| [rad]")
    fig.colorbar(im, ax=axes[1:].tolist(), shrink=0.8)
    fig.suptitle(f"Fig. 5: validity of SP ({vm.reference}, {vm.duration:g} s, ±100 N·m, 1 kHz); ★ paper joint")
    return fig


def plot_fig6(runs: dict[str, Trajectory]) -> Figure:
    """Step responses: link/motor position, link/motor velocity, commanded torque."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    first = next(iter(runs.values()))
    axes[0].plot(first.t, first.q_d, "k--", lw=1, label="q_d")
    for name, tr in runs.items():
        c = color(name)
        axes[0].plot(tr.t, tr.q, color=c, label=f"{name} q")
        axes[0].plot(tr.t, tr.theta, color=c, lw=0.8, ls=":", label=f"{name} θ")
        axes[1].plot(tr.t, tr.dq, color=c, label=name)
        axes[1].plot(tr.t, tr.dtheta, color=c, lw=0.8, ls=":")
        axes[2].plot(tr.t, tr.tau_m_cmd, color=c, label=name)
    _limits(axes[2], first.joint.tau_max)
    axes[0].set_ylabel("position [rad]")
    axes[1].set_ylabel(r"velocity [rad/s] ($\dot\theta$ dotted)")
    axes[2].set_ylabel("τ_m,cmd [N·m]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=6, ncol=4)
    axes[2].set_ylim(-1.7 * first.joint.tau_max, 1.7 * first.joint.tau_max)
    fig.suptitle("Fig. 6: step 0 → 0.26 rad (θ dotted)")
    return fig


def plot_fig7(runs: dict[str, Trajectory]) -> Figure:
    """Septic 0 → 0.26 rad: link position of all five, MPC-fast's torque split below."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    first = next(iter(runs.values()))
    axes[0].plot(first.t, first.q_d, "k--", lw=1, label="q_d")
    for name, tr in runs.items():
        axes[0].plot(tr.t, tr.q, color=color(name), label=name)
        axes[1].plot(tr.t, tr.q - tr.q_d, color=color(name), label=name)
    fast = runs[MPCFast.name]
    axes[2].plot(fast.t, fast.tau_m_slow, color="tab:green", label="τ_m,slow")
    axes[2].plot(fast.t, fast.tau_m_fast, color="tab:orange", label="τ_m,fast")
    axes[2].plot(fast.t, fast.tau_m, color="k", lw=1.2, label="τ_m (total)")
    axes[0].set_ylabel("q [rad]")
    axes[1].set_ylabel("q − q_d [rad]")
    axes[2].set_ylabel("MPC-fast torque [N·m]")
    axes[2].set_xlabel("t [s]")
    for a in axes:
        a.legend(fontsize=7, ncol=3)
    fig.suptitle("Fig. 7: septic trajectory 0 → 0.26 rad and MPC-fast's torque components")
    return fig


def plot_fig8(runs: dict[str, Trajectory]) -> Figure:
    """Chirp: link velocities (left) and commanded motor torques (right), one row per controller.

    Each torque row shows its whole range (SP's command reaches ≈318 N·m before its stop: an
    axis cut at ±1.6 τ_max hid it). The shaded last N_P·Ts before the chirp's end (20 s) is
    where a controller that previews the reference (MPC-full, MPC-slow) already sees it end:
    the chirp stops at full speed (q̇_d 3.77 rad/s → 0 with q_d held), and MPC-full's spike
    to ±τ_max there is its answer to that step in the previewed velocity, not an instability
    (without the preview it stays at ≈30 N·m)."""
    n = len(runs)
    fig, axes = plt.subplots(n, 2, figsize=(12, 1.9 * n + 1.2), sharex=True, constrained_layout=True, squeeze=False)
    end = max(tr.t[-1] + tr.joint.Ts for tr in runs.values())  # the chirp's T
    for i, (name, tr) in enumerate(runs.items()):
        c = color(name)
        axes[i, 0].plot(tr.t, tr.dq_d, "k", lw=0.6, label=r"$\dot q_d$")
        axes[i, 0].plot(tr.t, tr.dq, color=c, lw=0.8, label=rf"{name} $\dot q$")
        axes[i, 1].plot(tr.t, tr.tau_m_cmd, color=c, lw=0.6, label=f"{name} τ_m,cmd")
        _limits(axes[i, 1], tr.joint.tau_max)
        peak = float(np.nanmax(np.abs(tr.tau_m_cmd))) if len(tr.t) else 0.0
        top = max(1.25 * tr.joint.tau_max, 1.1 * peak)  # the whole command, and the limits
        axes[i, 1].set_ylim(-top, top)
        preview = make_controller(name, tr.joint, tr.gains).preview if name in CONTROLLERS else 0
        window = preview * tr.joint.Ts  # [s] how far ahead it reads the reference
        if preview > 1 and tr.t[-1] + tr.joint.Ts >= end:  # it ran to the end and looks ahead
            for a in axes[i]:
                a.axvspan(end - window, end, color="0.8", lw=0)
            last = tr.t >= end - window
            before = (tr.t >= end - window - 1.0) & ~last
            k = int(np.argmax(np.abs(tr.tau_m_cmd[last])))
            if abs(tr.tau_m_cmd[last][k]) > 1.5 * np.max(np.abs(tr.tau_m_cmd[before]), initial=0.0):  # a spike
                axes[i, 1].annotate(
                    f"its {window * 1e3:.0f} ms preview sees the chirp stop at {end:g} s\n"
                    + r"($\dot q_d$ from full speed to 0): "
                    + f"{tr.tau_m_cmd[last][k]:+.0f} N·m",
                    (tr.t[last][k], tr.tau_m_cmd[last][k]),
                    xytext=(0.8, 0.92),
                    textcoords="axes fraction",
                    ha="right",
                    va="top",
                    fontsize=7,
                    arrowprops={"arrowstyle": "->", "lw": 0.8},
                )
        if tr.stop is not None:
            for a in axes[i]:
                a.axvline(tr.stop.t, color="r", lw=1)
            axes[i, 0].set_title(f"{name}: safety stop at {tr.stop.t:.2f} s", fontsize=8, color="r")
        axes[i, 0].set_ylabel("[rad/s]")
        axes[i, 1].set_ylabel("[N·m]")
        axes[i, 0].legend(fontsize=7, loc="upper left")
        axes[i, 1].legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(
        "Fig. 8: chirp 0 → 4 Hz: velocities (left), commanded motor torques (right; dotted ±τ_max, "
        "each row's axis to its whole command)"
    )
    return fig


def plot_fig9(runs: dict[str, Trajectory]) -> Figure:
    """Pendulum impact while holding q = 0: position, velocity, torque (τ_ext shaded)."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    first = next(iter(runs.values()))
    for name, tr in runs.items():
        c = color(name)
        axes[0].plot(tr.t, tr.q, color=c, label=name)
        axes[1].plot(tr.t, tr.dq, color=c, label=name)
        axes[2].plot(tr.t, tr.tau_m_cmd, color=c, label=name)
    axes[2].fill_between(first.t, 0, first.tau_ext, color="k", alpha=0.15, label="τ_ext")
    _limits(axes[2], first.joint.tau_max)
    axes[0].set_ylabel("q [rad]")
    axes[1].set_ylabel(r"$\dot q$ [rad/s]")
    axes[2].set_ylabel("τ_m,cmd [N·m]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, ncol=3)
    axes[2].legend(fontsize=7, ncol=3)
    fig.suptitle("Fig. 9: pendulum impact on the link (hold q_d = 0)")
    return fig
